#!/usr/bin/env bash
# shellcheck disable=SC2046  # args() is split into words on purpose
# Records the data sets and runs the whole peer comparison; by hand only (hours: GPyTorch's
# 3000-epoch runs take 30 to 80 CPU minutes each). Run from anywhere; the data sets land in
# data/ beside this file (git-ignored), the results in OUT (default
# bench/results/<UTC date>-<machine>/gpytorch, the machine from bench/machine.sh): long/
# (GPyTorch, full budget), speed/ (GPyTorch's cost per epoch with 2 threads), ed/ (envdrift
# under the stopping rule before 2026-12-18: one-step ftol 1e-9, gtol 1e-6), converge/
# (envdrift, default options: the convergence rule), sweep/ (envdrift at smaller L-BFGS caps)
# and results/ (merged with ed/). Usage: bash run.sh [EPOCHS]   (default 3000, the paper's budget)
set -euo pipefail
OUT=${OUT:-$(dirname "$0")/../results/$(date -u +%F)-$(bash "$(dirname "$0")/../machine.sh")/gpytorch}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
cd "$(dirname "$0")"
PY=${PY:-../../.venv/bin/python}
BIN=${BIN:-../../target/release/envdrift}
EPOCHS=${1:-3000}
mkdir -p data "$OUT"/{long,speed,ed,converge,sweep,results}
for env in pendulum lunar-lander; do
  [ -f data/$env-train.jsonl ] || $PY record.py --env $env --steps 20000 --seed 0 --out data/$env-train.jsonl
  [ -f data/$env-prod.jsonl ] || $PY record.py --env $env --steps 6000 --seed 200 --drift-at 3000 --out data/$env-prod.jsonl
done
args() { # data set, monitor -> the common arguments
  local lt=""; [ "$1" = lunar-lander ] && lt="--label-transform lunar-lander"
  echo "--data data/$1-train.jsonl --prod data/$1-prod.jsonl --monitor $2 $lt"
}
caps() { # the caps measured on 2026-12-12
  case "$1-$2" in pendulum-*) echo "25 50 100 200" ;; lunar-lander-action) echo "50 100 200" ;; *) echo "50 100" ;; esac
}
for env in pendulum lunar-lander; do
  for m in action state; do
    # GPyTorch with one thread, two runs at a time on the two cores.
    $PY compare.py --only gpytorch --threads 1 --epochs "$EPOCHS" $(args $env $m) --out "$OUT/long/$env-$m.json" &
    if [ "$(jobs -r | wc -l)" -ge 2 ]; then wait -n; fi
  done
done
wait
for env in pendulum lunar-lander; do
  for m in action state; do
    $PY compare.py --only gpytorch --threads 2 --epochs 20 $(args $env $m) --out "$OUT/speed/$env-$m.json"
    $PY compare.py --only envdrift --envdrift "$BIN" --threads 2 $(args $env $m) --out "$OUT/ed/$env-$m.json" \
      --envdrift-arg=--tol=1e-9 --envdrift-arg=--tol-window=1 --envdrift-arg=--gtol=1e-6
    $PY compare.py --only envdrift --envdrift "$BIN" --threads 2 $(args $env $m) --out "$OUT/converge/$env-$m.json"
    for k in $(caps $env $m); do
      $PY compare.py --only envdrift --envdrift "$BIN" --threads 2 --max-iters "$k" $(args $env $m) \
        --out "$OUT/sweep/$env-$m-$k.json"
    done
    $PY merge.py --gpytorch "$OUT/long/$env-$m.json" --envdrift "$OUT/ed/$env-$m.json" \
      --out "$OUT/results/$env-$m.json"
  done
done
$PY table.py "$OUT/results" "$OUT/speed" "$OUT/sweep"
$PY table.py "$OUT/results" "$OUT/speed" "$OUT/sweep" "$OUT/converge"
