#!/usr/bin/env bash
# Records the data sets and runs the whole peer comparison; by hand only (hours: GPyTorch's
# 3000-epoch runs take 30 to 80 CPU minutes each). Run from anywhere; results land beside this
# file in long/ (GPyTorch, full budget), speed/ (GPyTorch's cost per epoch with 2 threads),
# ed/ (envdrift under the stopping rule before 2026-12-18: one-step ftol 1e-9, gtol 1e-6),
# converge/ (envdrift, default options: the convergence rule), sweep/ (envdrift at smaller
# L-BFGS caps) and results/ (merged with ed/). Usage: bash run.sh [EPOCHS]   (default 3000, the paper's budget)
set -euo pipefail
cd "$(dirname "$0")"
PY=${PY:-../../.venv/bin/python}
BIN=${BIN:-../../target/release/envdrift}
EPOCHS=${1:-3000}
mkdir -p data long speed ed converge sweep results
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
    $PY compare.py --only gpytorch --threads 1 --epochs "$EPOCHS" $(args $env $m) --out long/$env-$m.json &
    if [ "$(jobs -r | wc -l)" -ge 2 ]; then wait -n; fi
  done
done
wait
for env in pendulum lunar-lander; do
  for m in action state; do
    $PY compare.py --only gpytorch --threads 2 --epochs 20 $(args $env $m) --out speed/$env-$m.json
    $PY compare.py --only envdrift --envdrift "$BIN" --threads 2 $(args $env $m) --out ed/$env-$m.json \
      --envdrift-arg=--tol=1e-9 --envdrift-arg=--tol-window=1 --envdrift-arg=--gtol=1e-6
    $PY compare.py --only envdrift --envdrift "$BIN" --threads 2 $(args $env $m) --out converge/$env-$m.json
    for k in $(caps $env $m); do
      $PY compare.py --only envdrift --envdrift "$BIN" --threads 2 --max-iters "$k" $(args $env $m) \
        --out sweep/$env-$m-$k.json
    done
    $PY merge.py --gpytorch long/$env-$m.json --envdrift ed/$env-$m.json --out results/$env-$m.json
  done
done
$PY table.py results speed sweep
$PY table.py results speed sweep converge
