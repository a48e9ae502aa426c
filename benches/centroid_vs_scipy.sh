#!/usr/bin/env bash
# The centroid estimate against scipy.spatial.HalfspaceIntersection + centroid, in one run.
# Installs numpy and scipy from PyPI into target/centroid-venv (never committed), builds the
# `centroid_scipy` bench binary and runs benches/centroid_vs_scipy.py with it.
# Usage: benches/centroid_vs_scipy.sh
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/centroid-venv
if ! "$venv/bin/python" -c "import numpy, scipy" 2>/dev/null; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet numpy scipy
fi
binary=$(cargo bench --bench centroid_scipy --no-run --message-format=json 2>/dev/null \
    | "$venv/bin/python" -c 'import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m["target"]["name"] == "centroid_scipy" and m.get("executable"):
        print(m["executable"])')
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
"$venv/bin/python" -c 'import scipy, numpy; print(f"scipy {scipy.__version__}, numpy {numpy.__version__}")'
"$venv/bin/python" benches/centroid_vs_scipy.py "$binary" "$work"
