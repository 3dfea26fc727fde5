"""KSWIN: envdrift against river 0.26.1, statistically (their random draws differ, so
detection indices cannot match; the distributions of the outcomes should).

20 stationary N(0,1) streams and 20 streams with a one-sigma mean shift at step 3,000, 6,000
values each (numpy seeds 100+s and 200+s); both detectors with defaults and seed s. Prints
false alarms on the stationary streams, alarms before the shift, detection delays, and
river's KSWIN update rate.

    python -m venv .venv && .venv/bin/pip install river==0.26.1 numpy
    cargo build --release
    .venv/bin/python bench/detectors/kswin_vs_river.py target/release/envdrift
"""
import statistics
import subprocess
import sys
import time

import numpy as np
from river import drift


def streams():
    for s in range(20):
        yield "stationary", s, np.random.default_rng(100 + s).normal(size=6000)
    for s in range(20):
        xs = np.random.default_rng(200 + s).normal(size=6000)
        xs[3000:] += 1.0
        yield "shift", s, xs


def river_kswin(xs, seed):
    d = drift.KSWIN(seed=seed)
    out = []
    for i, x in enumerate(xs):
        d.update(float(x))
        if d.drift_detected:
            out.append(i)
    return out


def envdrift_kswin(binary, xs, seed):
    text = "".join(f"{x!r}\n" for x in xs.tolist())
    cmd = [binary, "detect", "--river", "--detector", "kswin", "--param", f"seed={seed}"]
    res = subprocess.run(cmd, input=text, capture_output=True, text=True, check=True)
    return [int(line) for line in res.stdout.split()]


def main():
    binary = sys.argv[1] if len(sys.argv) > 1 else "target/release/envdrift"
    results = {"river": {"stationary": [], "shift": []}, "envdrift": {"stationary": [], "shift": []}}
    river_s, updates = 0.0, 0
    for kind, seed, xs in streams():
        t0 = time.perf_counter()
        results["river"][kind].append(river_kswin(xs, seed))
        river_s += time.perf_counter() - t0
        updates += len(xs)
        results["envdrift"][kind].append(envdrift_kswin(binary, xs, seed))
    for name, r in results.items():
        false_alarms = sum(len(d) for d in r["stationary"])
        before = sum(sum(1 for i in d if i < 3000) for d in r["shift"])
        delays = [min((i for i in d if i >= 3000), default=None) for d in r["shift"]]
        caught = [x - 3000 for x in delays if x is not None]
        print(
            f"{name:9s} stationary: {false_alarms} alarms in 120000 updates "
            f"({false_alarms / 120000:.3%}); shift runs: {before} alarms before step 3000, "
            f"caught {len(caught)}/20, delay median {statistics.median(caught)}, max {max(caught)}"
        )
    print(f"river KSWIN: {updates / river_s:.0f} updates/s ({updates} updates)")


if __name__ == "__main__":
    main()
