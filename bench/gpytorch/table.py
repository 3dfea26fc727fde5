"""Prints the Markdown tables of docs/performance.md and docs/performance-history.md ("Training")
from compare.py results (bench/gpytorch/README.md has the commands).

    python table.py RESULTS [SPEED [SWEEP [CONVERGED]]]

RESULTS holds one merged result per data set and monitor (merge.py); SPEED, if given, holds
short 2-thread GPyTorch runs of the same data (compare.py --only gpytorch --threads 2
--epochs 20) for GPyTorch's cost per epoch with the paper's 2 threads; SWEEP, if given, holds
envdrift runs at smaller L-BFGS caps (compare.py --only envdrift --max-iters K, files named
DATA-MONITOR-K.json) for envdrift's own accuracy against cost; CONVERGED, if given, holds
envdrift runs with today's default stopping rule (compare.py --only envdrift, DATA-MONITOR.json),
compared with RESULTS' envdrift side (the 1000-iteration default before the rule).
"""
import glob
import json
import os
import sys

from compare import DRIFT_AT, auc

PAPER_EPOCHS = 3000


def fmt(v):
    return f"{v:.3g}"


def load_dir(path):
    out = {}
    for p in sorted(glob.glob(os.path.join(path, "*.json"))):
        r = json.load(open(p))
        out[os.path.basename(p)[:-5]] = r
    return out


def drift_auc(side):
    sc = side.get("prod_scores")
    return auc(sc[:DRIFT_AT], sc[DRIFT_AT:]) if sc and len(sc) > DRIFT_AT else float("nan")


def name(r):
    return r["data"].replace("-train.jsonl", "")


def first_epoch_at_or_below(curve, target):
    for c in curve:
        if sum(c["heldout_mse"]) <= target:
            return c
    return None


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "--pair":
        # python table.py --pair BEFORE AFTER SPEED RESULTS: two envdrift builds side by side
        # (compare.py --only envdrift with each), against GPyTorch's full budget.
        pair_table(load_dir(sys.argv[2]), load_dir(sys.argv[3]), load_dir(sys.argv[4]),
                   load_dir(sys.argv[5]))
        return
    results = load_dir(sys.argv[1] if len(sys.argv) > 1 else "results")
    speed = load_dir(sys.argv[2]) if len(sys.argv) > 2 else {}
    sweep = load_dir(sys.argv[3]) if len(sys.argv) > 3 else {}
    converged = load_dir(sys.argv[4]) if len(sys.argv) > 4 else {}
    if converged:
        converged_table(results, speed, converged)
        return

    print("Accuracy: held-out MSE per output (last 4,000 rows of the file)\n")
    print("| data | monitor | output | envdrift | GPyTorch, final epoch | GPyTorch, range over "
          "its last 5 checkpoints | envdrift / GPyTorch |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for key, r in results.items():
        e, g = r["envdrift"], r["gpytorch"]
        last = g["curve"][-5:]
        for j, (a, b) in enumerate(zip(e["heldout_mse"], g["heldout_mse"])):
            lo = min(c["heldout_mse"][j] for c in last)
            hi = max(c["heldout_mse"][j] for c in last)
            print(f"| {name(r)} | {r['monitor']}{' (' + key.split('-')[-1] + ')' if key.endswith('validation') else ''} "
                  f"| {j} | {fmt(a)} | {fmt(b)} | {fmt(lo)} to {fmt(hi)} | {a / b:.3g} |")
        sa, sb = sum(e["heldout_mse"]), sum(g["heldout_mse"])
        print(f"| {name(r)} | {r['monitor']} | sum | {fmt(sa)} | {fmt(sb)} | | {sa / sb:.3g} |")

    print("\nCost, and what the models make of the production file\n")
    print("| data | monitor | envdrift CPU s (wall s), L-BFGS iterations (max) | GPyTorch "
          "epochs run, CPU s (1 thread) | GPyTorch s/epoch with 2 threads, wall (CPU) | the paper's "
          "3000 epochs with 2 threads, wall (s/epoch x 3000) | wall speed-up | first GPyTorch checkpoint at or "
          "below envdrift's summed MSE | drift AUC envdrift / GPyTorch | score Pearson / "
          "Spearman |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for key, r in results.items():
        e, g = r["envdrift"], r["gpytorch"]
        s = speed.get(key.replace("-validation", ""), {}).get("gpytorch")
        if s:
            per_wall, per_cpu = s["train_s_per_epoch"], s["cpu_s_per_epoch"]
            budget = per_wall * PAPER_EPOCHS
            sp = (f"{per_wall:.3f} ({per_cpu:.3f}) | {budget / 60:.1f} min "
                  f"| {budget / e['wall_s']:.0f}x")
        else:
            sp = " | | "
        hit = first_epoch_at_or_below(g["curve"], sum(e["heldout_mse"]))
        hit = f"epoch {hit['epoch']} ({hit['cpu_s']:.0f} CPU s)" if hit else "none"
        print(f"| {name(r)} | {r['monitor']}{' (validation)' if key.endswith('validation') else ''} "
              f"| {e['cpu_s']:.0f} ({e['wall_s']:.0f}), {max(e['iterations'])} "
              f"| {g['epochs']}, {g['cpu_s']:.0f} | {sp} | {hit} "
              f"| {drift_auc(e):.3f} / {drift_auc(g):.3f} "
              f"| {r.get('prod_score_pearson', float('nan')):.3f} / {r.get('prod_score_spearman', float('nan')):.3f} |")

    if not sweep:
        return
    print("\nenvdrift at smaller L-BFGS caps, against GPyTorch's final result\n")
    print("| data | monitor | --max-iters | held-out MSE, sum over outputs | / GPyTorch's final "
          "| CPU s (wall s) | drift AUC | the paper's 3000 GPyTorch epochs with 2 threads / this wall |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    rows = []
    for key, r in sweep.items():
        base = key.rsplit("-", 1)[0]
        rows.append((base, int(key.rsplit("-", 1)[1]), r))
    for base, k, r in sorted(rows, key=lambda t: (t[0], t[1])):
        e = r["envdrift"]
        full = results.get(base)
        g = full["gpytorch"] if full else None
        ratio = f"{sum(e['heldout_mse']) / sum(g['heldout_mse']):.3g}" if g else ""
        s2 = speed.get(base, {}).get("gpytorch")
        sp = f"{s2['train_s_per_epoch'] * PAPER_EPOCHS / e['wall_s']:.0f}x" if s2 else ""
        print(f"| {name(r)} | {r['monitor']} | {k} | {fmt(sum(e['heldout_mse']))} | {ratio} "
              f"| {e['cpu_s']:.0f} ({e['wall_s']:.0f}) | {drift_auc(e):.3f} | {sp} |")


def converged_table(results, speed, converged):
    print("envdrift with the convergence rule, against the 1000-iteration default before it "
          "and GPyTorch's full budget\n")
    print("| data | monitor | iterations per output (stop) | held-out MSE, sum: rule / before "
          "/ GPyTorch final | rule / before | wall s (CPU s): rule / before | the paper's 3000 "
          "GPyTorch epochs with 2 threads / rule's wall | the same in CPU s | drift AUC: rule / before "
          "/ GPyTorch |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for key, r in converged.items():
        e = r["envdrift"]
        full = results.get(key, {})
        b, g = full.get("envdrift"), full.get("gpytorch")
        stops = e.get("stop") or ["stop not recorded"] * len(e["iterations"])
        its = ", ".join(f"{i} ({s})" for i, s in zip(e["iterations"], stops))
        se = sum(e["heldout_mse"])
        sb = sum(b["heldout_mse"]) if b else float("nan")
        sg = sum(g["heldout_mse"]) if g else float("nan")
        s2 = speed.get(key, {}).get("gpytorch")
        sp, cp = speedups(s2, e)
        bw = f"{b['wall_s']:.0f} ({b['cpu_s']:.0f})" if b else ""
        print(f"| {name(r)} | {r['monitor']} | {its} | {fmt(se)} / {fmt(sb)} / {fmt(sg)} "
              f"| {se / sb:.3g} | {e['wall_s']:.1f} ({e['cpu_s']:.0f}) / {bw} | {sp} | {cp} "
              f"| {drift_auc(e):.3f} / {drift_auc(b or {}):.3f} / {drift_auc(g or {}):.3f} |")


def speedups(gpytorch_speed, run):
    """GPyTorch's cost of the paper's 3000 epochs over a run's, in wall and in CPU time
    ("" without a speed measurement)."""
    if not gpytorch_speed:
        return "", ""
    wall = gpytorch_speed["train_s_per_epoch"] * PAPER_EPOCHS / run["wall_s"]
    cpu = gpytorch_speed["cpu_s_per_epoch"] * PAPER_EPOCHS / run["cpu_s"]
    return f"{wall:.0f}x", f"{cpu:.0f}x"


def pair_table(before, after, speed, results):
    print("| data | monitor | iterations per output: after / before | held-out MSE, sum: after "
          "/ before / GPyTorch final | wall s (CPU s): after / before | the paper's 3000 GPyTorch "
          "epochs with 2 threads / after's wall | the same in CPU s | drift AUC: after / before |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for key, r in after.items():
        a = r["envdrift"]
        b = before.get(key, {}).get("envdrift")
        g = results.get(key, {}).get("gpytorch")
        s2 = speed.get(key, {}).get("gpytorch")
        its = f"{'+'.join(map(str, a['iterations']))} / {'+'.join(map(str, b['iterations'])) if b else ''}"
        sa = sum(a["heldout_mse"])
        sb = sum(b["heldout_mse"]) if b else float("nan")
        sg = sum(g["heldout_mse"]) if g else float("nan")
        sp, cp = speedups(s2, a)
        bw = f"{b['wall_s']:.1f} ({b['cpu_s']:.0f})" if b else ""
        print(f"| {name(r)} | {r['monitor']} | {its} | {fmt(sa)} / {fmt(sb)} / {fmt(sg)} "
              f"| {a['wall_s']:.1f} ({a['cpu_s']:.0f}) / {bw} | {sp} | {cp} "
              f"| {drift_auc(a):.3f} / {drift_auc(b or {}):.3f} |")


if __name__ == "__main__":
    main()
