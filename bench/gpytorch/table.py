"""Prints the results/*.json of compare.py as the Markdown table in docs/performance.md."""
import glob
import json
import sys

rows = []
for path in sorted(glob.glob((sys.argv[1] if len(sys.argv) > 1 else "results") + "/*.json")):
    r = json.load(open(path))
    e, g = r["envdrift"], r["gpytorch"]
    per_epoch_cpu = g["cpu_s"] / g["epochs"]
    fmt = lambda v: ", ".join(f"{x:.3g}" for x in v)
    rows.append(
        f"| {r['data'].replace('-train.jsonl', '')} | {r['monitor']} | {fmt(e['heldout_mse'])} "
        f"| {e['cpu_s']:.1f} ({e['wall_s']:.0f}) | {max(e['iterations'])} "
        f"| {g['epochs']}: {fmt(g['heldout_mse'])} | {g['cpu_s']:.1f} ({g['train_s']:.0f}) "
        f"| {per_epoch_cpu * 3000 / 3600:.1f} h | {per_epoch_cpu * 3000 / e['cpu_s']:.0f}x "
        f"| {g['cpu_s'] / e['cpu_s']:.1f}x | {r['prod_score_pearson']:.3f} / {r['prod_score_spearman']:.3f} |")
print("| data | monitor | envdrift held-out MSE per output | envdrift CPU s (wall s) | L-BFGS iters (max) "
      "| GPyTorch epochs: held-out MSE per output | GPyTorch CPU s (wall s) "
      "| GPyTorch 3000 epochs, CPU (extrapolated) | speed-up vs 3000 epochs | CPU ratio at the cap "
      "| prod score Pearson / Spearman |")
print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
print("\n".join(rows))
