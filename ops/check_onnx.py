#!/usr/bin/env python3
"""Runs an exported policy (`learner export --format onnx`) with onnxruntime on given inputs and
compares its outputs with the project's own inference (tests/tests/onnx_export.rs).

    python3 ops/check_onnx.py MODEL.onnx CASE.json

CASE.json holds `inputs` (history, proprio, command: lists of rows) and `expected`
(action_mean, estimate, joint_targets). Prints one JSON object: the largest absolute
difference per output and the model's metadata; exits 1 when any exceeds `tolerance`.
"""

import json
import sys

import numpy as np
import onnxruntime


def main():
    model_path, case_path = sys.argv[1], sys.argv[2]
    with open(case_path) as f:
        case = json.load(f)
    session = onnxruntime.InferenceSession(model_path, providers=["CPUExecutionProvider"])
    feeds = {name: np.asarray(rows, dtype=np.float32) for name, rows in case["inputs"].items()}
    names = [output.name for output in session.get_outputs()]
    results = dict(zip(names, session.run(names, feeds)))
    differences = {
        name: float(np.max(np.abs(results[name] - np.asarray(expected, dtype=np.float32))))
        for name, expected in case["expected"].items()
    }
    metadata = session.get_modelmeta().custom_metadata_map
    print(json.dumps({"max_abs_difference": differences, "metadata": metadata,
                      "onnxruntime": onnxruntime.__version__}))
    tolerance = case.get("tolerance", 1e-5)
    sys.exit(0 if all(d <= tolerance for d in differences.values()) else 1)


if __name__ == "__main__":
    main()
