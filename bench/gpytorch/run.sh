#!/usr/bin/env bash
# Records the data sets and runs every comparison; results land in results/. By hand only.
# Usage: bash run.sh [EPOCHS_PENDULUM] [EPOCHS_LUNAR]   (run from bench/gpytorch)
set -euo pipefail
cd "$(dirname "$0")"
PY=${PY:-../../.venv/bin/python}
BIN=${BIN:-../../target/release/envdrift}
EP=${1:-8}
EL=${2:-4}
mkdir -p data results
for env in pendulum lunar-lander; do
  [ -f data/$env-train.jsonl ] || $PY record.py --env $env --steps 20000 --seed 0 --out data/$env-train.jsonl
  [ -f data/$env-prod.jsonl ] || $PY record.py --env $env --steps 6000 --seed 200 --drift-at 3000 --out data/$env-prod.jsonl
done
for m in action state; do
  $PY compare.py --envdrift $BIN --data data/pendulum-train.jsonl --prod data/pendulum-prod.jsonl \
    --monitor $m --epochs $EP --out results/pendulum-$m.json
  $PY compare.py --envdrift $BIN --data data/lunar-lander-train.jsonl --prod data/lunar-lander-prod.jsonl \
    --monitor $m --label-transform lunar-lander --epochs $EL --out results/lunar-lander-$m.json
done
