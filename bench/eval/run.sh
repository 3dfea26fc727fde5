#!/usr/bin/env bash
# The full evaluation: every recorded environment of the held-out set, the paper's method and
# envdrift's defaults on the same fits, with the report (docs/evaluation.md). Usage:
#   bash bench/eval/run.sh [RECORDINGS=/work/recordings] [OUT] [eval args...]
# OUT defaults to bench/results/<UTC date>-<machine>/eval/holdout (bench/machine.sh); the
# committed run is bench/results/2026-12-18-epyc-2core/eval/holdout.
# Environments without a recorded set are skipped (and named). The paper's scale is the
# default of `envdrift eval` (20,000 training rows, 100 inducing points, 1000 L-BFGS
# iterations); pass e.g. `--train-steps 5000 --inducing 50 --max-iters 300` for the scale of
# the committed results.
set -euo pipefail
rec="${1:-/work/recordings}"; shift || true
out="${1:-bench/results/$(date -u +%F)-$(bash "$(dirname "$0")/../machine.sh")/eval/holdout}"; shift || true
bin="${ENVDRIFT_BIN:-target/release/envdrift}"
data=()
for env in pendulum mountain-car lunar-lander reacher; do
  if [ -f "$rec/holdout/$env/manifest.json" ]; then
    data+=(--data "$rec/holdout/$env")
  else
    echo "skipping $env: no $rec/holdout/$env/manifest.json" >&2
  fi
done
[ ${#data[@]} -gt 0 ] || { echo "no recorded sets under $rec/holdout" >&2; exit 2; }
mkdir -p "$out"
"$bin" eval "${data[@]}" --variant paper --variant envdrift --report "$out/report" --json "$@" \
  > "$out/results.json"
echo "wrote $out/results.json and $out/report/index.html"
