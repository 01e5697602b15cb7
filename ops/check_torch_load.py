#!/usr/bin/env python3
"""Loads a project policy file (`learner export`, safetensors) into PyTorch modules built from
the documented names alone (common/src/nn/weights.rs), with `load_state_dict(strict=True)`,
runs them on given inputs (a canonicalized policy through the mirror tables of its `mirror`
metadata) and compares with the project's own inference
(tests/tests/torch_load.rs).

    python3 ops/check_torch_load.py POLICY.safetensors CASE.json

CASE.json holds `inputs` (history, proprio, command: lists of rows) and `expected`
(action_mean, estimate). Prints one JSON object: the largest absolute difference per output,
the tensor names loaded and the torch version; exits 1 when a difference exceeds `tolerance`
(load_state_dict itself raises on a missing, unexpected or misshapen tensor).
"""

import json
import sys

import torch
from safetensors import safe_open
from safetensors.torch import load_file

# The layout of common/src/layout.rs: o_H 210, estimate 29 = v̂ 3 + ĉ logits 6 + ẑ 20, actor
# input 74 = o_p 42 + command 3 + [v̂, sigmoid(ĉ), ẑ] 29, 12 joints.
HISTORY_DIM, ESTIMATE_DIM, ACTOR_INPUT_DIM, NUM_JOINTS = 210, 29, 74, 12
COLLISION_LOGITS = slice(3, 9)


def mlp(sizes):
    """nn.Sequential(Linear, ELU, …, Linear), as the weights file names its layers."""
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(torch.nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(torch.nn.ELU())
    return torch.nn.Sequential(*layers)


def main():
    path, case_path = sys.argv[1], sys.argv[2]
    with safe_open(path, framework="pt") as f:
        metadata = f.metadata()
    hidden = json.loads(metadata["network"])
    # A canonicalized policy (network.mirror_canonicalization) carries its mirror tables.
    mirror = json.loads(metadata["mirror"]) if hidden.get("mirror_canonicalization") else None
    policy = torch.nn.Module()
    policy.estimator = mlp([HISTORY_DIM, *hidden["proprio_encoder_hidden"], ESTIMATE_DIM])
    policy.actor = mlp([ACTOR_INPUT_DIM, *hidden["actor_hidden"], NUM_JOINTS])
    policy.log_std = torch.nn.Parameter(torch.zeros(NUM_JOINTS))
    state = load_file(path)
    if any(name.startswith("proprio_normalizer") for name in state):
        sys.exit("this check runs policies without an observation normaliser")
    policy.load_state_dict(state, strict=True)

    with open(case_path) as f:
        case = json.load(f)
    inputs = {name: torch.tensor(rows, dtype=torch.float32) for name, rows in case["inputs"].items()}
    def mirrored(name, x):
        table = mirror[name]
        return x[:, table["source"]] * torch.tensor(table["sign"], dtype=torch.float32)

    def canonical(name, x, right):
        # Rows commanded to the right (v_y < 0) are mirrored: out[i] = sign[i] * x[source[i]].
        return torch.where(right, mirrored(name, x), x) if mirror else x

    with torch.no_grad():
        right = inputs["command"][:, 1:2] < 0
        history = canonical("history", inputs["history"], right)
        proprio = canonical("proprio", inputs["proprio"], right)
        command = canonical("command", inputs["command"], right)
        estimate = policy.estimator(history)
        seen = estimate.clone()
        seen[:, COLLISION_LOGITS] = torch.sigmoid(estimate[:, COLLISION_LOGITS])
        actor_input = torch.cat([proprio, command, seen], dim=1)
        action_mean = canonical("actions", policy.actor(actor_input), right)
        estimate = canonical("estimate", estimate, right)
    results = {"action_mean": action_mean, "estimate": estimate}
    differences = {
        name: float((results[name] - torch.tensor(expected)).abs().max())
        for name, expected in case["expected"].items()
    }
    print(json.dumps({"max_abs_difference": differences, "tensors": sorted(state),
                      "torch": torch.__version__}))
    tolerance = case.get("tolerance", 1e-5)
    sys.exit(0 if all(d <= tolerance for d in differences.values()) else 1)


if __name__ == "__main__":
    main()
