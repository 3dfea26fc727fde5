"""river's detectors' update rates on this machine, for docs/performance.md ("Detectors"):
the same 10,000 N(0, 1) values and river's defaults as `benches/detectors.rs`
(`detector_update`), timed from Python, best of --repeat runs of each.

    python -m venv .venv && .venv/bin/pip install river==0.26.1 numpy
    .venv/bin/python bench/detectors/river_rates.py [--repeat 5]

Prints one line per detector and a JSON line at the end. Prob CUSUM has no river
counterpart.
"""
import argparse
import json
import os
import time

import numpy as np
from river import drift

N = 10_000


def rate(make, xs):
    d = make()
    t0 = time.perf_counter()
    for x in xs:
        d.update(x)
    return len(xs) / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    xs = [float(x) for x in np.random.default_rng(1).normal(size=N)]
    detectors = {
        "page-hinkley": drift.PageHinkley,
        "adwin": drift.ADWIN,
        "kswin": lambda: drift.KSWIN(seed=1),
    }
    best = {}
    for name, make in detectors.items():
        best[name] = max(rate(make, xs) for _ in range(args.repeat))
        print(f"river {name:13s} {best[name]:>12,.0f} updates/s (best of {args.repeat})")
    print(json.dumps({"updates_per_s": best, "load_average": os.getloadavg()}))


if __name__ == "__main__":
    main()
