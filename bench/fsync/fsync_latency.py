#!/usr/bin/env python3
"""fdatasync latency of appending one alarm-sized line, as the alarm writer does
(docs/performance.md, "Publish-to-alarm latency"): an alarm is synced before it is published,
so this is the floor under its latency on the disk that holds the alarm log.

    bench/fsync/fsync_latency.py [DIR] [N]   # default: the temporary directory (where
                                             # bench/throughput/throughput.sh keeps its
                                             # alarm log), 300 syncs

Writes 251 bytes and fdatasyncs N times, 5 ms apart, and prints the percentiles in ms.
"""

import os
import sys
import tempfile
import time


def main() -> None:
    if any(a in ("-h", "--help") for a in sys.argv[1:]):
        print(__doc__)
        return
    if any(a.startswith("-") for a in sys.argv[1:]):
        sys.exit(f"no options but -h: {' '.join(sys.argv[1:])}\n{__doc__}")
    where = sys.argv[1] if len(sys.argv) > 1 else tempfile.gettempdir()
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 300
    os.makedirs(where, exist_ok=True)
    fd, path = tempfile.mkstemp(prefix="fsync-latency-", dir=where)
    took = []
    try:
        for _ in range(n):
            os.write(fd, b"x" * 250 + b"\n")
            t = time.perf_counter()
            os.fdatasync(fd)
            took.append((time.perf_counter() - t) * 1e3)
            time.sleep(0.005)
    finally:
        os.close(fd)
        os.unlink(path)
    took.sort()

    def q(p: float) -> float:
        return took[min(len(took) - 1, max(0, int(p * len(took) + 0.5) - 1))]

    load = open("/proc/loadavg").read().split()[:3]
    print(
        f"fdatasync of one appended line, {n} syncs in {where}: p50 {q(0.5):.2f} ms, "
        f"p90 {q(0.9):.2f} ms, p99 {q(0.99):.2f} ms, max {took[-1]:.2f} ms (load {' '.join(load)})"
    )


if __name__ == "__main__":
    main()
