#!/usr/bin/env bash
# The GP mean against the machine's floor, side by side in one run: the C kernel
# (gp_floor.c: dimension-major distances, vectorised exp under -O3 -march=native -ffast-math)
# at m = 100 and d = 6 and 22, then criterion's estimates of envdrift's vector path and of the
# format-3 scalar path it replaced, and the ratios. Timings are noisy on a shared machine: read
# the ratios, and rerun.
#   bash bench/gp_floor/gp_floor.sh [path/to/gp_floor.c]   # default ../shared/bench/gp_floor.c,
#                                                          # relative to the repository's root
set -euo pipefail
cd "$(dirname "$0")/../.."
src="${1:-../shared/bench/gp_floor.c}"
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
for d in 6 22; do
    cc -O3 -march=native -ffast-math -DM=100 -DD="$d" -o "$out/floor$d" "$src" -lm
    "$out/floor$d" 2000000 | tee "$out/floor$d.txt"
done
cargo bench --no-default-features --bench gp_step -- 'gp_mean_one_output' 2>&1 | tee "$out/bench.txt" | grep -E "^gp_mean|time:" || true
python3 - "$out" <<'PY'
import re, sys, pathlib
out = pathlib.Path(sys.argv[1])
text = (out / "bench.txt").read_text()
est = {}
for name, t, unit in re.findall(r"(gp_mean_one_output/\S+)\s+time:\s+\[\S+ \S+ (\S+) (\S+) ", text):
    est[name] = float(t) * {"ns": 1.0, "µs": 1e3, "us": 1e3, "ps": 1e-3}[unit]
for d in (6, 22):
    floor = float(re.search(r"dimension-major.*?([\d.]+) ns/prediction", (out / f"floor{d}.txt").read_text()).group(1))
    v = est.get(f"gp_mean_one_output/vector/m100_d{d}")
    r = est.get(f"gp_mean_one_output/reference/m100_d{d}")
    if v is None or r is None:
        sys.exit(f"missing criterion estimates for d={d}: {sorted(est)}")
    print(f"m=100 d={d}: floor {floor:.0f} ns, vector {v:.0f} ns ({v / floor:.2f}x floor), "
          f"format-3 scalar {r:.0f} ns ({r / floor:.2f}x floor, {r / v:.2f}x the vector path)")
PY
