#!/usr/bin/env python3
"""Slow and idle clients against a running cmm-accuracy (issue 10, item 4).

Opens CONNECTIONS connections to ADDR, split over PROCESSES client processes (each process
has its own open-file limit). `slow` connections send a request head one byte every 2 s
(slowloris); `silent` ones send nothing (half-open from the server's side). While they are
open, a normal client makes 20 requests on new connections; the script prints their latency,
the server's RSS and open file descriptors before, during and after, and how many of the
slow connections the server closed. Loopback only; every loop is bounded.

usage: slow_clients.py HOST:PORT SERVER_PID CONNECTIONS [slow|silent] [PROCESSES] [HOLD_S]
"""
import asyncio
import multiprocessing
import os
import sys
import time


def rss_mb(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def fds(pid):
    return len(os.listdir(f"/proc/{pid}/fd"))


async def hold(host, port, count, mode, hold_s, report):
    writers, closed, opened = [], 0, 0

    async def one():
        nonlocal closed, opened
        try:
            reader, writer = await asyncio.wait_for(asyncio.open_connection(host, port), 10)
        except (OSError, asyncio.TimeoutError):
            return
        opened += 1
        writers.append(writer)
        head = b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: " + b"a" * 1000
        try:
            deadline = time.monotonic() + hold_s
            i = 0
            while time.monotonic() < deadline:
                if mode == "slow":
                    writer.write(head[i % len(head):i % len(head) + 1])
                    await writer.drain()
                    i += 1
                try:
                    data = await asyncio.wait_for(reader.read(1), 2)
                    if data == b"":
                        closed += 1
                        return
                except asyncio.TimeoutError:
                    pass
        except OSError:
            closed += 1

    tasks = []
    for _ in range(count):
        tasks.append(asyncio.create_task(one()))
        if len(tasks) % 200 == 0:
            await asyncio.sleep(0.01)
    await asyncio.gather(*tasks)
    report.put(("opened", opened))
    report.put(("closed_by_server", closed))
    for w in writers:
        w.close()


def worker(host, port, count, mode, hold_s, report):
    asyncio.run(hold(host, port, count, mode, hold_s, report))


async def normal_requests(host, port, n=20):
    times = []
    for _ in range(n):
        start = time.monotonic()
        try:
            reader, writer = await asyncio.wait_for(asyncio.open_connection(host, port), 5)
            writer.write(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
            await writer.drain()
            data = await asyncio.wait_for(reader.read(), 5)
            writer.close()
            ok = data.startswith(b"HTTP/1.1 200")
        except (OSError, asyncio.TimeoutError):
            ok = False
        times.append((time.monotonic() - start, ok))
        await asyncio.sleep(0.1)
    return times


def main():
    addr, pid, count = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    mode = sys.argv[4] if len(sys.argv) > 4 else "slow"
    processes = int(sys.argv[5]) if len(sys.argv) > 5 else 1
    hold_s = float(sys.argv[6]) if len(sys.argv) > 6 else 8
    host, port = addr.rsplit(":", 1)
    port = int(port)
    print(f"server before: RSS {rss_mb(pid):.1f} MB, {fds(pid)} fds")
    report = multiprocessing.Queue()
    procs = [
        multiprocessing.Process(
            target=worker, args=(host, port, count // processes, mode, hold_s, report)
        )
        for _ in range(processes)
    ]
    for p in procs:
        p.start()
    time.sleep(min(3, hold_s / 2))
    peak_rss, peak_fds = rss_mb(pid), fds(pid)
    times = asyncio.run(normal_requests(host, port))
    peak_rss, peak_fds = max(peak_rss, rss_mb(pid)), max(peak_fds, fds(pid))
    for p in procs:
        p.join(hold_s + 30)
    events = {}
    while not report.empty():
        key, value = report.get()
        events[key] = events.get(key, 0) + value
    time.sleep(2)
    lat = sorted(t for t, _ in times)
    served = sum(ok for _, ok in times)
    print(
        f"{count} {mode} connections ({events.get('opened', 0)} opened, "
        f"{events.get('closed_by_server', 0)} closed by the server within {hold_s:.0f} s)"
    )
    print(
        f"normal client: {served}/{len(times)} served, p50 {lat[len(lat) // 2] * 1e3:.1f} ms, "
        f"max {lat[-1] * 1e3:.1f} ms"
    )
    print(f"server during: RSS {peak_rss:.1f} MB, {peak_fds} fds")
    print(f"server after:  RSS {rss_mb(pid):.1f} MB, {fds(pid)} fds")


if __name__ == "__main__":
    main()
