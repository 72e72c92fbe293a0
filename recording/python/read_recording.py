#!/usr/bin/env python3
"""Summarise a tactile recording (MCAP) with nothing but PyPI's `mcap` package.

    python3 read_recording.py FILE

Prints one JSON object:

    {"topics": {topic: message count}, "header": {the "tactile" metadata},
     "first": {topic: the first message on it, decoded}}

Every message must be JSON whose keys are exactly its schema's properties; the script exits
with status 1 and says which message when one is not. It is the Python peer of the Rust crate
`tactile-recording` (see recording/README.md) and its test (recording/tests/python_reader.rs).
Needs: python3 -m pip install mcap zstandard lz4
"""

import json
import sys

from mcap.reader import make_reader


def main(argv):
    if len(argv) != 2:
        print("usage: read_recording.py FILE", file=sys.stderr)
        return 2
    path = argv[1]
    topics = {}
    first = {}
    header = {}
    properties = {}  # schema id -> set of property names
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for metadata in reader.iter_metadata():
            if metadata.name == "tactile":
                header = dict(metadata.metadata)
        for index, (schema, channel, message) in enumerate(
            reader.iter_messages(log_time_order=False)
        ):
            if channel.message_encoding != "json":
                continue  # not one of ours: skipped, like the Rust reader does
            obj = json.loads(message.data)
            if schema is not None and schema.encoding == "jsonschema":
                if schema.id not in properties:
                    properties[schema.id] = set(json.loads(schema.data)["properties"])
                if set(obj) != properties[schema.id]:
                    print(
                        f"{path}: message {index} on {channel.topic}: keys {sorted(obj)} "
                        f"differ from schema {schema.name}'s {sorted(properties[schema.id])}",
                        file=sys.stderr,
                    )
                    return 1
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            first.setdefault(channel.topic, obj)
    json.dump({"topics": topics, "header": header, "first": first}, sys.stdout, sort_keys=True)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
