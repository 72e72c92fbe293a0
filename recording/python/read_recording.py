#!/usr/bin/env python3
"""Summarise a tactile recording (MCAP) with nothing but PyPI's `mcap` package.

    python3 read_recording.py FILE

Prints one JSON object:

    {"topics": {topic: message count}, "header": {the "tactile" metadata},
     "first": {topic: the first message on it, decoded},
     "attachments": [{"name", "media_type", "size"}]}

Every message must be JSON with every required key of its schema and no key the schema does
not declare (the flight recorder's topics leave out absent optional fields); the script exits
with status 1 and says which message when one is not. It is the Python peer of the Rust crate
`tactile-recording` (see recording/README.md) and its test (recording/tests/python_reader.rs).
Needs: python3 -m pip install mcap zstandard lz4
"""

import json
import os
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
    properties = {}  # schema id -> (set of property names, set of required names)
    attachments = []
    if not os.path.isfile(path):
        print(f"read_recording.py: {path} is not a file; give a recording (.mcap)", file=sys.stderr)
        return 2
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for metadata in reader.iter_metadata():
            if metadata.name == "tactile":
                header = dict(metadata.metadata)
        for attachment in reader.iter_attachments():
            attachments.append(
                {
                    "name": attachment.name,
                    "media_type": attachment.media_type,
                    "size": len(attachment.data),
                }
            )
        for index, (schema, channel, message) in enumerate(
            reader.iter_messages(log_time_order=False)
        ):
            if channel.message_encoding != "json":
                continue  # not one of ours: skipped, like the Rust reader does
            obj = json.loads(message.data)
            if schema is not None and schema.encoding == "jsonschema":
                if schema.id not in properties:
                    parsed = json.loads(schema.data)
                    properties[schema.id] = (
                        set(parsed["properties"]),
                        set(parsed.get("required", [])),
                    )
                declared, required = properties[schema.id]
                keys = set(obj)
                if not (required <= keys <= declared):
                    print(
                        f"{path}: message {index} on {channel.topic}: keys {sorted(keys)} "
                        f"do not fit schema {schema.name}: required {sorted(required)}, "
                        f"declared {sorted(declared)}",
                        file=sys.stderr,
                    )
                    return 1
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            first.setdefault(channel.topic, obj)
    json.dump(
        {"topics": topics, "header": header, "first": first, "attachments": attachments},
        sys.stdout,
        sort_keys=True,
    )
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
