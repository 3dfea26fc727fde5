#!/usr/bin/env bash
# The figures behind the incident defaults (docs/operations.md, "Incidents"): the mean
# normalised score over consecutive spans of SPAN steps, on undrifted Pendulum runs and on the
# demo's drifted one (gravity 10 -> 10.5 from step 3000), scored with the model `envdrift demo`
# trains (seed 0) and replayed with its detector (Prob CUSUM); then the incident `replay` makes
# of the drifted run followed by an undrifted one (the drift ends at step 6000).
#
#   bash bench/incident_spans/incident_spans.sh [ENVDRIFT_BINARY] [SPAN...]  # defaults: target/release, 500 250
set -euo pipefail
bin=${1:-target/release/envdrift}
shift || true
spans=("${@:-500 250}")
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
"$bin" demo --dir "$dir" --rate 0 >/dev/null 2>&1
"$bin" sim --env pendulum --steps 6000 --seed 2 --drift-at 3000 --out "$dir/drift.jsonl" >/dev/null
for seed in 11 12 13; do
    "$bin" sim --env pendulum --steps 6000 --seed "$seed" --out "$dir/ref$seed.jsonl" >/dev/null
done
for run in drift ref11 ref12 ref13; do
    "$bin" replay --model "$dir/gp-action.envdrift" --data "$dir/$run.jsonl" \
        --detector prob-cusum --scores "$dir/$run.csv" 2>/dev/null >/dev/null
done
# The default is one word, "500 250": split on purpose.
# shellcheck disable=SC2048,SC2086
python3 - "$dir" ${spans[*]} <<'PY'
import csv, sys
d = sys.argv[1]
def spans(name, n, lo=0, hi=None):
    z = [float(r["score"]) for r in csv.DictReader(open(f"{d}/{name}.csv")) if r["score"]]
    z = z[lo:hi]
    return [sum(z[i:i + n]) / n for i in range(0, len(z) - n + 1, n)]
for n in map(int, sys.argv[2:]):
    undrifted = spans("drift", n, 0, 3000) + sum((spans(f"ref{s}", n) for s in (11, 12, 13)), [])
    drifted = spans("drift", n, 3000)
    for name, m in (("undrifted", undrifted), ("drifted", drifted)):
        print(f"{name:9} {len(m):3} spans of {n}: mean score from {min(m):+.3f} to {max(m):+.3f}")
PY
cat "$dir/drift.jsonl" "$dir/ref11.jsonl" >"$dir/drift_then_ref.jsonl"
"$bin" replay --model "$dir/gp-action.envdrift" --data "$dir/drift_then_ref.jsonl" \
    --detector prob-cusum 2>&1 | grep -v '^alarm'
