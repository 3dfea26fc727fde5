"""Joins a GPyTorch run and an envdrift run of compare.py (made with --only, possibly in
different places or at different times) into one result, with the score correlation and each
model's drift AUC on the production file.

    python merge.py --gpytorch long/lunar-lander-state.json --envdrift ed/lunar-lander-state.json \
        --out results/lunar-lander-state.json
"""
import argparse
import json

from compare import correlations, save


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--gpytorch", required=True)
    ap.add_argument("--envdrift", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    g, e = json.load(open(args.gpytorch)), json.load(open(args.envdrift))
    for key in ("data", "monitor", "rows", "train_rows", "inducing"):
        if g.get(key) != e.get(key):
            raise SystemExit(f"{key} differs: {g.get(key)!r} vs {e.get(key)!r}")
    result = {k: v for k, v in e.items() if k != "gpytorch"}
    result["gpytorch"] = g["gpytorch"]
    correlations(result)
    save(args.out, result)


if __name__ == "__main__":
    main()
