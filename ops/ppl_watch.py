#!/usr/bin/env python3
"""Watch a PPL-rs training run from Python: print each iteration's metrics as it is published
and save the run's latest weights. Written from docs/wire.md alone (the envelope, the metrics
JSON and the safetensors weights); needs `pip install eclipse-zenoh==1.10.2`.

    python3 ops/ppl_watch.py --run local --connect tcp/127.0.0.1:7447 \
        --iterations 3 --weights-out latest.safetensors

Prints one JSON object per metrics message (`{"iteration": …, "tracking_lin_vel": …, …}`), then
one describing the weights it fetched (`{"weights": {"policy_version": …, "tensors": …}}`).
Exits 1 when nothing valid arrives in time, 2 on a bad command line.
"""

import argparse
import json
import struct
import sys
import time
import zlib

import zenoh

ENVELOPE = struct.Struct("<4sHBBQIQQII")  # docs/wire.md: 44 bytes, little-endian
MAGIC = b"PPLW"
FORMAT_VERSION = 3
KINDS = {1: "trajectory", 2: "weights", 3: "metrics", 4: "control"}
# The metrics printed by default (any key of metrics.jsonl may be asked with --keys).
DEFAULT_KEYS = ["env_steps", "tracking_lin_vel", "mean_reward", "charts/env_steps_per_s"]


class BadMessage(ValueError):
    """Bytes that are not a valid PPL-rs message."""


def decode(data: bytes):
    """The envelope's fields and the payload, after every check docs/wire.md asks for."""
    if len(data) < ENVELOPE.size:
        raise BadMessage(f"{len(data)} bytes, shorter than the {ENVELOPE.size}-byte envelope")
    (magic, version, kind, _reserved, run_id, sender_id, policy_version, sequence, length,
     crc) = ENVELOPE.unpack_from(data)
    if magic != MAGIC:
        raise BadMessage(f"magic {magic!r}, not a PPL-rs message")
    if version != FORMAT_VERSION:
        raise BadMessage(f"format version {version}, this client reads {FORMAT_VERSION}")
    payload = data[ENVELOPE.size:]
    if len(payload) != length:
        raise BadMessage(f"payload of {len(payload)} bytes, the envelope says {length}")
    if zlib.crc32(payload) != crc:
        raise BadMessage("payload checksum mismatch")
    header = {
        "kind": KINDS.get(kind, f"unknown {kind}"),
        "run_id": run_id,
        "sender_id": sender_id,
        "policy_version": policy_version,
        "sequence": sequence,
    }
    return header, payload


def safetensors_summary(payload: bytes):
    """Tensor count, names and metadata of a safetensors file (u64 length + JSON header)."""
    if len(payload) < 8:
        raise BadMessage("weights payload shorter than a safetensors header")
    (header_len,) = struct.unpack_from("<Q", payload)
    if 8 + header_len > len(payload):
        raise BadMessage("safetensors header runs past the payload")
    header = json.loads(payload[8:8 + header_len])
    metadata = header.pop("__metadata__", {})
    return {"tensors": len(header), "names": sorted(header), "metadata": metadata}


def open_session(connect, mode):
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("connect/endpoints", json.dumps(connect))
    config.insert_json5("scouting/multicast/enabled", "false")
    if mode == "client":
        config.insert_json5("listen/endpoints", "[]")
    return zenoh.open(config)


def watch_metrics(session, run, iterations, keys, timeout_s):
    """Prints `iterations` metrics messages of `run`, all of the run id the first carried;
    returns how many it printed and that run id."""
    subscriber = session.declare_subscriber(f"ppl/{run}/metrics")
    deadline = time.monotonic() + timeout_s
    seen, run_id = 0, None
    while seen < iterations and time.monotonic() < deadline:
        sample = subscriber.try_recv()
        if sample is None:
            time.sleep(0.05)
            continue
        try:
            header, payload = decode(sample.payload.to_bytes())
            if header["kind"] != "metrics":
                raise BadMessage(f"a {header['kind']} message on the metrics key")
            if run_id is not None and header["run_id"] != run_id:
                raise BadMessage(f"run id {header['run_id']:#x}, expected {run_id:#x}")
            message = json.loads(payload)
        except (BadMessage, ValueError) as error:
            print(f"refused a message: {error}", file=sys.stderr)
            continue
        run_id = header["run_id"]
        values = message["values"]
        line = {"iteration": message["iteration"], "run_id": f"{run_id:#018x}"}
        line.update({key: values.get(key) for key in keys})
        print(json.dumps(line), flush=True)
        seen += 1
    subscriber.undeclare()
    return seen, run_id


def fetch_weights(session, run, timeout_s, run_id):
    """The latest weights of `run` from the learner's queryable: (header, payload) or None."""
    for reply in session.get(f"ppl/{run}/weights", timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            header, payload = decode(reply.ok.payload.to_bytes())
        except BadMessage as error:
            print(f"refused a reply: {error}", file=sys.stderr)
            continue
        if header["kind"] == "weights" and (run_id is None or header["run_id"] == run_id):
            return header, payload
    return None


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", required=True, help="the run name ([run] name)")
    parser.add_argument("--connect", action="append", required=True,
                        help="an endpoint: the local learner's bus.listen or a router")
    parser.add_argument("--mode", choices=["client", "peer"], default="client")
    parser.add_argument("--iterations", type=int, default=3,
                        help="metrics messages to print before fetching the weights")
    parser.add_argument("--keys", default=",".join(DEFAULT_KEYS),
                        help="comma-separated metric names to print")
    parser.add_argument("--weights-out", help="where to save the fetched weights (safetensors)")
    parser.add_argument("--timeout-s", type=float, default=120.0)
    args = parser.parse_args()

    session = open_session(args.connect, args.mode)
    try:
        keys = [key for key in args.keys.split(",") if key]
        seen, run_id = watch_metrics(session, args.run, args.iterations, keys, args.timeout_s)
        if seen < args.iterations:
            print(f"only {seen} of {args.iterations} metrics messages in {args.timeout_s} s",
                  file=sys.stderr)
            return 1
        fetched = fetch_weights(session, args.run, 10.0, run_id)
        if fetched is None:
            print("no weights answered the query", file=sys.stderr)
            return 1
        header, payload = fetched
        summary = safetensors_summary(payload)
        if args.weights_out:
            with open(args.weights_out, "wb") as out:
                out.write(payload)
        print(json.dumps({"weights": {
            "policy_version": header["policy_version"],
            "run_id": f"{header['run_id']:#018x}",
            "bytes": len(payload),
            "tensors": summary["tensors"],
            "names": summary["names"],
            "contents": summary["metadata"].get("contents"),
            "network": json.loads(summary["metadata"].get("network", "null")),
        }}), flush=True)
        return 0
    finally:
        session.close()


if __name__ == "__main__":
    sys.exit(main())
