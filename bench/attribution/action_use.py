#!/usr/bin/env python3
"""How much the policy uses each action dimension in the attribution sets' production runs.

A single-dimension drift changes what one action dimension does; it shows in the data only on
the steps where the policy uses that dimension. For each recorded set (record.py --set
attribution --drift NAME) this prints, over the production runs' drifted parts (steps
drift_at..end), each action dimension's mean |a_j| and, for LunarLander, the share of steps on
which each engine fires (main: a0 > 0, throttle (a0 + 1) / 2; side: |a1| > 0.5, throttle |a1|;
and at |a1| <= 0.625, where 0.8 of the impulse is less than any undrifted side firing gives),
and the mean squared error the drift puts on the action label where the engine fires, if
the GP inferred the action exactly from the state change (Reacher: the torque is 0.75 a_j, so
(0.25 a_j)^2; LunarLander: the impulse is 0.8 of the throttle's, which a throttle 0.8 as large
would give, clipped to what an undrifted action can do).

    python3 bench/attribution/action_use.py /work/recordings/attribution/*

Only the Python standard library.
"""

import json
import sys
from pathlib import Path

SCALE = {"reacher": 150.0 / 200.0, "lunar-lander": 0.8}


def label_error(env, drift, a):
    """The squared error on the drifted dimension's label that the drift would cause if the
    model inferred the action that gives the observed effect in the undrifted env."""
    k = SCALE[env]
    if env == "reacher":
        j = 0 if drift == "joint0-gear" else 1
        return ((1 - k) * a[j]) ** 2
    if drift == "main-engine":
        if a[0] <= 0:
            return 0.0
        throttle = (min(a[0], 1.0) + 1) / 2  # 0.5..1
        seen = k * throttle  # the undrifted throttle giving that impulse (< 0.5: none does)
        a_seen = 2 * seen - 1 if seen >= 0.5 else -1e-5  # the label cleaning's "off"
        return (min(a[0], 1.0) - a_seen) ** 2
    if abs(a[1]) <= 0.5:
        return 0.0
    throttle = min(abs(a[1]), 1.0)
    seen = k * throttle
    a_seen = seen if seen > 0.5 else 0.0
    return (throttle - a_seen) ** 2


def main():
    print("| set | steps | mean abs(a0) | mean abs(a1) | main fires | side fires | side fires "
          "at most 0.625 | drifted dimension's label error per step (where it fires: mean) |")
    print("|---|---:|---:|---:|---:|---:|---:|---|")
    for d in map(Path, sys.argv[1:]):
        man = json.loads((d / "manifest.json").read_text())
        if "drift_name" not in man:
            continue
        env, drift, at = man["env"], man["drift_name"], man["drift_at"]
        n = 0
        absa = [0.0, 0.0]
        fires = [0, 0]
        weak_side = 0  # side firings with 0.8 |a1| <= 0.5: weaker than any undrifted firing
        err, err_n = 0.0, 0
        for entry in man["models"]:
            for rel in entry["production"]:
                with open(d / rel) as f:
                    for i, line in enumerate(f):
                        if i < at:
                            continue
                        a = json.loads(line)["action"]
                        n += 1
                        absa[0] += abs(a[0])
                        absa[1] += abs(a[1])
                        fires[0] += a[0] > 0
                        fires[1] += abs(a[1]) > 0.5
                        weak_side += 0.5 < abs(a[1]) <= 0.625
                        e = label_error(env, drift, a)
                        err += e
                        if env == "reacher" or (drift == "main-engine" and a[0] > 0) or (
                                drift == "side-engine" and abs(a[1]) > 0.5):
                            err_n += 1
        lander = env == "lunar-lander"
        fire = (f"{fires[0] / n:.3f} | {fires[1] / n:.3f} | {weak_side / n:.3f}" if lander
                else "- | - | -")
        print(f"| {d.name} | {n} | {absa[0] / n:.4f} | {absa[1] / n:.4f} | {fire} | "
              f"{err / n:.5f} ({err / max(err_n, 1):.5f}) |")


if __name__ == "__main__":
    main()
