#!/usr/bin/env bash
# The detector-parameter sweeps behind envdrift's detector defaults (docs/evaluation.md,
# "Detector parameters"), on the four tune recordings (seed base 0), never on the held-out
# ones. Each variant is envdrift's scoring and rules with river's detectors (the defaults
# before this sweep) and one or more detector parameters changed. Writes three gzipped
# `envdrift eval --json` files to OUT (default bench/results/<UTC date>-<machine>/eval/strict,
# the machine from bench/machine.sh); about 2 minutes each here.
#   bash bench/eval/sweep-detectors.sh [RECORDINGS=/work/recordings] [OUT]
#   python3 bench/eval/summarize.py --per-detector \
#     bench/results/2026-12-18-epyc-2core/eval/strict/sweep3-tune.json.gz
set -euo pipefail
rec="${1:-/work/recordings}"
out="${2:-bench/results/$(date -u +%F)-$(bash "$(dirname "$0")/../machine.sh")/eval/strict}"
bin="${ENVDRIFT_BIN:-target/release/envdrift}"
data=()
for env in pendulum mountain-car lunar-lander reacher; do
  data+=(--data "$rec/tune/$env")
done
scale=(--train-steps 5000 --inducing 50 --max-iters 300)
prev="base=envdrift,detectors=river"
k5="kswin.window_size=500,kswin.stat_size=100"
strict="$k5,ph.threshold=100,prob-cusum.p_limit=0.001"
mkdir -p "$out"
run() { # NAME VARIANT...
  local name=$1; shift
  local vs=()
  for v in "$@"; do vs+=(--variant "$v"); done
  "$bin" eval "${data[@]}" "${scale[@]}" --variant paper --variant "prev:$prev" "${vs[@]}" --json \
    | gzip -9 > "$out/$name.json.gz"
}
run sweep-tune "k3:$prev,kswin.alpha=0.001" "k4:$prev,kswin.alpha=0.0001" \
  "k5:$prev,kswin.alpha=0.00001" "pc01:$prev,prob-cusum.p_limit=0.01" \
  "pc001:$prev,prob-cusum.p_limit=0.001" "ph100:$prev,ph.threshold=100" \
  "ad4:$prev,adwin.delta=0.0002" "h300:$prev,hold=300"
run sweep2-tune "ph75:$prev,ph.threshold=75" "ph150:$prev,ph.threshold=150" \
  "pc1e-4:$prev,prob-cusum.p_limit=0.0001" "ad5:$prev,adwin.delta=0.00002" \
  "kw5:$prev,$k5" "kw5a4:$prev,$k5,kswin.alpha=0.0001" \
  "kw10a4:$prev,kswin.window_size=1000,kswin.stat_size=200,kswin.alpha=0.0001" \
  "kw3a5:$prev,kswin.window_size=300,kswin.stat_size=100,kswin.alpha=0.00001"
run sweep3-tune "kw3s6:$prev,kswin.window_size=300,kswin.stat_size=60" \
  "kw5s5:$prev,kswin.window_size=500,kswin.stat_size=50" \
  "kw10s1:$prev,kswin.window_size=1000,kswin.stat_size=100" \
  "kw5s1a3:$prev,$k5,kswin.alpha=0.001" "ad7:$prev,adwin.delta=0.0000002" \
  "A:$prev,$strict" "B:$prev,$strict,adwin.delta=0.00002" \
  "C:$prev,hold=300,$strict,adwin.delta=0.00002" \
  "Cp:base=paper,floor=0.001,hold=300,$strict,adwin.delta=0.00002"
echo "wrote $out/sweep-tune.json.gz, sweep2-tune.json.gz, sweep3-tune.json.gz"
