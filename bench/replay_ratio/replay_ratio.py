#!/usr/bin/env python3
"""Issue 13's replay goal: `envdrift replay` of 60,000 Pendulum steps with a GPAction model
(100 inducing points) against the same replay with a model-free monitor (AveStepRew), side by
side in one run.

    python3 bench/replay_ratio/replay_ratio.py [--bin target/release/envdrift] [--baseline OTHER_BINARY]
        [--repeat 15] [--steps 60000]

Simulates the steps once (`envdrift sim --env pendulum`), writes a synthetic 100-inducing-point
GPAction model of Pendulum's size (the `synthetic_model` example), then runs the replays
alternately, --repeat times each, and reports each one's median CPU time (user + system of the
child, from wait4: on a shared machine it says more than wall time) and wall time, and the
ratios. `--baseline` adds the same GP replay with another envdrift binary (an older build: one
step at a time). Python standard library only; prints a JSON line at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def run(cmd: list[str]) -> tuple[float, float]:
    """CPU seconds (user + sys) and wall seconds of one child."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"failed: {' '.join(cmd)}")
    return ru.ru_utime + ru.ru_stime, wall


def main() -> None:
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=str(target / "release" / "envdrift"))
    ap.add_argument("--example", default=str(target / "release" / "examples" / "synthetic_model"))
    ap.add_argument("--baseline", default=None, help="another envdrift binary for the GP replay")
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--steps", type=int, default=60000)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data, model = Path(tmp) / "pendulum.jsonl", Path(tmp) / "gp-action-100.envdrift"
        subprocess.run([a.bin, "sim", "--env", "pendulum", "--steps", str(a.steps), "--seed", "5",
                        "--out", str(data)], check=True, stdout=subprocess.DEVNULL)
        subprocess.run([a.example, "gp-action", "3", "1", "100", "0", str(model)], check=True,
                       stdout=subprocess.DEVNULL)
        # river's ADWIN in every build, so builds with other detector defaults compare alike.
        common = ["replay", "--data", str(data), "--detector", "adwin", "--param", "delta=0.002"]
        cases = {
            "model_free": [a.bin, *common, "--monitor", "avg-reward", "--mu", "-150", "--sigma", "80"],
            "gp_action": [a.bin, *common, "--model", str(model)],
        }
        if a.baseline:
            cases["gp_action_baseline"] = [a.baseline, *common, "--model", str(model)]
        times: dict[str, list[tuple[float, float]]] = {k: [] for k in cases}
        for _ in range(a.repeat):
            for k, cmd in cases.items():
                times[k].append(run(cmd))
    med = {k: {"cpu_s": statistics.median(c for c, _ in v), "wall_s": statistics.median(w for _, w in v)}
           for k, v in times.items()}
    base = med["model_free"]["cpu_s"]
    for k, m in med.items():
        print(f"{k:20s} median CPU {m['cpu_s'] * 1e3:7.1f} ms, wall {m['wall_s'] * 1e3:7.1f} ms, "
              f"CPU ratio to model-free {m['cpu_s'] / base:.3f}")
    print(json.dumps({"steps": a.steps, "repeat": a.repeat, "load_average": os.getloadavg(),
                      "median": med,
                      "ratio_cpu": {k: m["cpu_s"] / base for k, m in med.items()}}))


if __name__ == "__main__":
    main()
