#!/usr/bin/env python3
"""Reads PPL-rs recordings with Foxglove's own libraries, as a check that Foxglove can.

    python3 ops/check_recordings.py FILE.mcap ...     # MCAP files: the `mcap` reader
    python3 ops/check_recordings.py --live ws://HOST:PORT --seconds 3

Files are read with Foxglove's `mcap` package (summary, then every message); JSON channels
are parsed, `cdr` channels decoded from their `ros2msg` schema by `mcap-ros2-support`, the
decoder Foxglove's ROS 2 support is built on. `--live` connects to a live view (subprotocol
`foxglove.sdk.v1`, as the Foxglove app does), subscribes to every advertised channel and
decodes what arrives the same way.

Prints one JSON object: per file (or `live`) the message count per topic, and exits non-zero
when anything fails to read or decode.

Needs: pip install mcap mcap-ros2-support websocket-client
"""

import argparse
import json
import struct
import sys
import time


def decoder_for(schema_name, encoding, schema_text):
    """A function bytes -> message for a channel, or None for encodings not checked here."""
    if encoding == "json":
        return json.loads
    if encoding == "cdr":
        from mcap_ros2._dynamic import generate_dynamic

        decoders = generate_dynamic(schema_name, schema_text)
        return decoders[schema_name]
    return None


def check_file(path):
    from mcap.reader import make_reader

    counts = {}
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError(f"{path}: no summary (the file was not finished)")
        decoders = {}
        for channel_id, channel in summary.channels.items():
            schema = summary.schemas.get(channel.schema_id)
            if schema is None:
                raise ValueError(f"{path}: channel {channel.topic} has no schema")
            decoders[channel_id] = decoder_for(
                schema.name, channel.message_encoding, schema.data.decode()
            )
        for _schema, channel, message in reader.iter_messages():
            decode = decoders[channel.id]
            if decode is not None:
                decode(message.data)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def check_live(url, seconds):
    import websocket

    deadline = time.time() + 20
    while True:
        try:
            connection = websocket.create_connection(
                url, subprotocols=["foxglove.sdk.v1"], timeout=5
            )
            break
        except OSError:
            if time.time() > deadline:
                raise
            time.sleep(0.1)
    subscriptions = {}
    counts = {}
    end = time.time() + seconds
    while time.time() < end:
        try:
            frame = connection.recv()
        except websocket.WebSocketTimeoutException:
            continue
        if isinstance(frame, str):
            message = json.loads(frame)
            if message["op"] != "advertise":
                continue
            requests = []
            for channel in message["channels"]:
                subscription = len(subscriptions) + 1
                subscriptions[subscription] = (
                    channel["topic"],
                    decoder_for(channel["schemaName"], channel["encoding"], channel["schema"]),
                )
                requests.append({"id": subscription, "channelId": channel["id"]})
            connection.send(json.dumps({"op": "subscribe", "subscriptions": requests}))
        else:
            opcode = frame[0]
            if opcode != 1:
                continue
            subscription, _log_time_ns = struct.unpack_from("<IQ", frame, 1)
            topic, decode = subscriptions[subscription]
            if decode is not None:
                decode(frame[13:])
            counts[topic] = counts.get(topic, 0) + 1
    connection.close()
    return counts


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*")
    parser.add_argument("--live", help="ws://HOST:PORT of a live view")
    parser.add_argument("--seconds", type=float, default=3.0)
    args = parser.parse_args()
    report = {}
    for path in args.files:
        report[path] = check_file(path)
    if args.live:
        report["live"] = check_live(args.live, args.seconds)
    print(json.dumps(report))


if __name__ == "__main__":
    try:
        main()
    except Exception as error:  # every failure is a clear message and a non-zero exit
        print(f"error: {type(error).__name__}: {error}", file=sys.stderr)
        sys.exit(1)
