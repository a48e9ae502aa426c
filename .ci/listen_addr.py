#!/usr/bin/env python3
"""Prints the address of the `listening` line of a `serve --log-format json` log, if any."""
import json
import sys

for line in open(sys.argv[1]):
    try:
        entry = json.loads(line)
    except ValueError:
        continue
    if entry.get("message") == "listening":
        print(entry["addr"])
        break
