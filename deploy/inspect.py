#!/usr/bin/env python3
"""Inspect a running bgbg cell with Python's eclipse-zenoh (pip install eclipse-zenoh).

Joins the cell's hub in client mode and prints, as JSON lines:
  * the processes alive (liveliness tokens <prefix>/alive/<role>/<name>),
  * every process's JSON status (queryables <prefix>/status/<role>/<name>),
  * for --seconds: samples per key, with the zenoh encoding that names each message type.

Usage: deploy/inspect.py [--hub tcp/127.0.0.1:7447] [--prefix bgbg] [--seconds 2]
Exit status 1 when no process of the cell answers.
"""

import argparse
import collections
import json
import sys
import time

import zenoh


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hub", default="tcp/127.0.0.1:7447")
    ap.add_argument("--prefix", default="bgbg")
    ap.add_argument("--seconds", type=float, default=2.0)
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([args.hub]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:
        alive = sorted(
            str(reply.ok.key_expr)
            for reply in session.liveliness().get(f"{args.prefix}/alive/**", timeout=2.0)
            if reply.ok is not None
        )
        for key in alive:
            print(json.dumps({"alive": key}))

        statuses = 0
        for reply in session.get(f"{args.prefix}/status/**", timeout=2.0):
            if reply.ok is None:
                continue
            status = json.loads(reply.ok.payload.to_string())
            print(json.dumps({"status": str(reply.ok.key_expr), "encoding": str(reply.ok.encoding), "value": status}))
            statuses += 1

        counts = collections.Counter()
        encodings = {}

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            counts[key] += 1
            encodings[key] = str(sample.encoding)

        sub = session.declare_subscriber(f"{args.prefix}/**", on_sample)
        time.sleep(args.seconds)
        sub.undeclare()
        for key in sorted(counts):
            print(json.dumps({"key": key, "encoding": encodings[key], "samples": counts[key]}))

    return 0 if alive and statuses else 1


if __name__ == "__main__":
    sys.exit(main())
