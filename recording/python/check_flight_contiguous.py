#!/usr/bin/env python3
"""Check that a directory of flight recordings lost no cycle, with nothing but PyPI's `mcap`.

    python3 check_flight_contiguous.py DIR

Reads every `/flight/cycle` and `/flight/event` message of the `*.mcap` files in DIR, in name
order (the recorder names its files by start time and index), and prints one line: files, cycle
records, the first and last cycle numbers, gaps between consecutive cycle numbers and `dropped`
events. Exit status 0 when nothing was lost (no gap, no `dropped` event), 1 when something was,
2 when DIR holds no recording or a file cannot be read. The same check `tactile-bench soak`
makes in Rust, for recordings it did not analyse itself.
Needs: python3 -m pip install mcap zstandard lz4
"""

import glob
import json
import os
import sys

from mcap.reader import make_reader


def main(argv):
    if len(argv) != 2:
        print("usage: check_flight_contiguous.py DIR", file=sys.stderr)
        return 2
    files = sorted(glob.glob(os.path.join(argv[1], "*.mcap")))
    if not files:
        print(f"check_flight_contiguous.py: no .mcap file in {argv[1]}", file=sys.stderr)
        return 2
    prev = first = None
    gaps = cycles = dropped = 0
    for path in files:
        try:
            with open(path, "rb") as f:
                for _, channel, msg in make_reader(f).iter_messages(
                    topics=["/flight/cycle", "/flight/event"]
                ):
                    record = json.loads(msg.data)
                    if channel.topic == "/flight/event":
                        dropped += record.get("kind") == "dropped"
                        continue
                    cycle = record["cycle"]
                    first = cycle if first is None else first
                    gaps += prev is not None and cycle != prev + 1
                    prev = cycle
                    cycles += 1
        except Exception as e:  # the reader's errors have no common base class
            print(f"check_flight_contiguous.py: {path}: {e}", file=sys.stderr)
            return 2
    print(
        f"files {len(files)}, cycle records {cycles}, cycles {first} to {prev}, "
        f"gaps {gaps}, dropped events {dropped}"
    )
    return 0 if gaps == 0 and dropped == 0 else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
