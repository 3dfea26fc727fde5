#!/usr/bin/env bash
# The sweep behind envdrift's default score and detection rules (docs/evaluation.md,
# "Choosing the defaults"): every variant below on the *tune* recordings of one environment,
# the same fitted GPs for all of them. Usage:
#   bash bench/eval/sweep.sh ENV [RECORDINGS=/work/recordings] [extra eval args...]
# writes OUT/sweep-ENV.json (OUT defaults to bench/results/<UTC date>-<machine>/eval, the
# machine from bench/machine.sh); summarise with python3 bench/eval/summarize.py.
set -euo pipefail
env="$1"; shift
rec="${1:-/work/recordings}"; shift || true
bin="${ENVDRIFT_BIN:-target/release/envdrift}"
dir="${OUT:-$(dirname "$0")/../results/$(date -u +%F)-$(bash "$(dirname "$0")/../machine.sh")/eval}"
mkdir -p "$dir"
out="$dir/sweep-$env.json"
variants=(
  paper
  "wm:sign=window-mean"
  "keep:reset=false"
  "wm-keep:sign=window-mean,reset=false"
  "skip5:skip=5,sign=window-mean,reset=false"
  "mse-f1e-3:floor=0.001,sign=window-mean,reset=false"
  "mse-f1e-2:floor=0.01,sign=window-mean,reset=false"
  "ssr:score=ssr,sign=window-mean,reset=false"
  "ssr-skip5:score=ssr,skip=5,sign=window-mean,reset=false"
  "ssr-f1:score=ssr,floor=1,sign=window-mean,reset=false"
  "nlpd:score=nlpd,sign=window-mean,reset=false"
  "nlpd-skip5:score=nlpd,skip=5,sign=window-mean,reset=false"
)
args=()
for v in "${variants[@]}"; do args+=(--variant "$v"); done
"$bin" eval --data "$rec/tune/$env" --train-steps 5000 --inducing 50 --max-iters 300 \
  "${args[@]}" --json "$@" > "$out"
echo "wrote $out"
