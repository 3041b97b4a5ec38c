#!/usr/bin/env python3
"""Reads the eval stage's MCAP files with the `mcap` package and prints what they hold as JSON.

    python scripts/check_mcap.py FILE.mcap...

For each file: the header's profile, the schemas (name -> encoding), the channels (topic ->
schema name, message encoding), the chunk compressions, the message count per topic from
the summary and from reading every message, and per episode (in file order) its id and the
number of messages of each topic between its /episode and its /outcome. Every message is
decoded as JSON and checked against its schema's required fields (top level, and those of
array items one level down); a message that fails is reported and makes the exit status 1.
"""

import json
import sys

from mcap.reader import make_reader


def missing(schema, msg, where=""):
    out = []
    for key in schema.get("required", []):
        if key not in msg:
            out.append(f"{where}{key}")
    for key, sub in schema.get("properties", {}).items():
        if sub.get("type") == "array" and key in msg:
            for i, item in enumerate(msg[key]):
                out += missing(sub.get("items", {}), item, f"{where}{key}[{i}].")
        elif sub.get("type") == "object" and key in msg:
            out += missing(sub, msg[key], f"{where}{key}.")
    return out


def check(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        schemas = {s.id: s for s in summary.schemas.values()}
        parsed = {i: json.loads(s.data) for i, s in schemas.items()}
        channels = summary.channels
        info = {
            "profile": header.profile,
            "schemas": {s.name: s.encoding for s in schemas.values()},
            "channels": {
                c.topic: [schemas[c.schema_id].name, c.message_encoding] for c in channels.values()
            },
            "compression": sorted({c.compression for c in summary.chunk_indexes}),
            "summary_counts": {
                channels[i].topic: n for i, n in summary.statistics.channel_message_counts.items()
            },
            "counts": {},
            "episodes": [],
            "errors": [],
        }
        last_time = 0
        episode = None
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            msg = json.loads(message.data)
            topic = channel.topic
            info["counts"][topic] = info["counts"].get(topic, 0) + 1
            bad = missing(parsed[schema.id], msg)
            if bad and len(info["errors"]) < 10:
                info["errors"].append(f"{topic} message {message.sequence}: missing {bad}")
            if message.log_time < last_time and len(info["errors"]) < 10:
                info["errors"].append(f"{topic} message {message.sequence}: time goes back")
            last_time = message.log_time
            if topic == "/episode":
                episode = {"id": msg["episode"], "counts": {}}
                info["episodes"].append(episode)
            if episode is not None:
                episode["counts"][topic] = episode["counts"].get(topic, 0) + 1
            if topic == "/outcome":
                episode["success"] = msg["success"]
                episode = None
        return info


def main():
    out = {p: check(p) for p in sys.argv[1:]}
    print(json.dumps(out, indent=1, sort_keys=True))
    return 1 if any(v["errors"] for v in out.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
