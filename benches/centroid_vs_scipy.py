#!/usr/bin/env python3
"""The centroid estimate against scipy.spatial.HalfspaceIntersection plus a polygon centroid,
on the same configurations, side by side in one run (issue 9, "Speed").

Usage: centroid_vs_scipy.py RUST_BENCH_BINARY WORK_DIR   (benches/centroid_vs_scipy.sh does it all)

1. `RUST_BENCH_BINARY write WORK_DIR` writes, for each N in 16 .. 65 536, four bounded
   configurations as rows (a_x, a_y, b) of the half-planes a.t < b of the feasible set, plus
   configs.json with the interior point and the Rust centroid of each.
2. For each N, interleaved: scipy is timed on those configurations (median of 15 batches of
   HalfspaceIntersection + centroid, cycling through the four), then `RUST_BENCH_BINARY time N`
   times `estimate_centroid` on the same four the same way (exact polygon, centroid, Jacobians,
   covariance and the noise-free polygon for predicted_rms_m: more work than scipy does).
3. Every configuration's scipy centroid must equal the Rust centroid to 1e-9 relative, or the
   script exits 1.

Interior point handed to Qhull: the true common error of the generator, which is at least
0.5 m inside every constraint (benches/support/random_roads.rs); scipy needs one and finding
it (e.g. with linprog) would only add to scipy's time.
"""

import json
import os
import subprocess
import sys
import time

import numpy as np
from scipy.spatial import HalfspaceIntersection

BATCHES = 15
BATCH_SECONDS = 0.02
RELATIVE_TOLERANCE = 1e-9


def scipy_centroid(halfspaces, interior):
    """Centroid of {t : A t + c <= 0} via Qhull, then the shoelace formula on the vertices
    ordered by angle about the interior point."""
    hs = HalfspaceIntersection(halfspaces, interior)
    p = hs.intersections - interior
    p = p[np.argsort(np.arctan2(p[:, 1], p[:, 0]))]
    x, y = p[:, 0], p[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    twice_area = cross.sum()
    cx = ((x + xn) * cross).sum() / (3.0 * twice_area)
    cy = ((y + yn) * cross).sum() / (3.0 * twice_area)
    return np.array([cx, cy]) + interior, 0.5 * twice_area


def median_time(call, count):
    """Median over BATCHES of the mean time per call, cycling through `count` inputs."""
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < BATCH_SECONDS and calls < 1_000_000:
        call(calls % count)
        calls += 1
    per_batch = max(calls, count)
    samples = []
    for _ in range(BATCHES):
        start = time.perf_counter()
        for i in range(per_batch):
            call(i % count)
        samples.append((time.perf_counter() - start) / per_batch)
    return sorted(samples)[BATCHES // 2]


def fmt(seconds):
    return f"{seconds * 1e6:.1f} µs" if seconds < 1e-3 else f"{seconds * 1e3:.2f} ms"


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    binary, work = sys.argv[1], sys.argv[2]
    subprocess.run([binary, "write", work], check=True)
    with open(os.path.join(work, "configs.json")) as f:
        configs = json.load(f)
    counts = sorted({c["n"] for c in configs})
    worst = 0.0
    rows = []
    print(f"load average before: {os.getloadavg()}", flush=True)
    for n in counts:
        inputs = []
        for c in (c for c in configs if c["n"] == n):
            rows_ab = np.fromfile(os.path.join(work, c["file"]), dtype="<f8").reshape(-1, 3)
            # a.t < b  <=>  a.t - b <= 0 (Qhull's [A; c] with A t + c <= 0).
            halfspaces = np.column_stack([rows_ab[:, :2], -rows_ab[:, 2]])
            interior = np.array(c["interior"])
            centroid, area = scipy_centroid(halfspaces, interior)
            ours = np.array(c["centroid"])
            error = np.linalg.norm(centroid - ours) / np.linalg.norm(ours)
            worst = max(worst, error)
            if not error <= RELATIVE_TOLERANCE:
                print(f"N = {n}, config {c['k']} (seed {c['seed']}): scipy centroid {centroid} "
                      f"against ours {ours}: relative difference {error:.2e}", file=sys.stderr)
                sys.exit(1)
            if not abs(area - c["area_m2"]) <= RELATIVE_TOLERANCE * c["area_m2"]:
                print(f"N = {n}, config {c['k']}: area {area} against ours {c['area_m2']}",
                      file=sys.stderr)
                sys.exit(1)
            inputs.append((halfspaces, interior))
        scipy_s = median_time(lambda i: scipy_centroid(*inputs[i]), len(inputs))
        out = subprocess.run([binary, "time", str(n)], check=True, capture_output=True, text=True)
        rust_s = json.loads(out.stdout.strip().splitlines()[-1])["median_s"]
        rows.append((n, scipy_s, rust_s))
        print(f"N = {n:6}: scipy {fmt(scipy_s):>10}, ours {fmt(rust_s):>10}, "
              f"scipy / ours = {scipy_s / rust_s:6.2f}", flush=True)
    print(f"load average after: {os.getloadavg()}")
    print(f"centroids agree on all {len(configs)} configurations: worst relative "
          f"difference {worst:.1e} (tolerance {RELATIVE_TOLERANCE:.0e})")
    print("\n| N | scipy HalfspaceIntersection + centroid | estimate_centroid | scipy / ours |")
    print("| --- | --- | --- | --- |")
    for n, s, r in rows:
        mark = "" if s / r >= 5.0 else " (below 5)"
        print(f"| {n} | {fmt(s)} | {fmt(r)} | {s / r:.1f}×{mark} |")


if __name__ == "__main__":
    main()
