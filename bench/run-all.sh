#!/usr/bin/env bash
# Regenerates the results of every benchmark that needs nothing beyond the repository's own
# release build and its .venv, into one folder: bench/results/<UTC date>-<machine>/ (the
# machine named by bench/machine.sh). Run from anywhere, on a quiet machine (the figures of
# docs/performance.md were taken with nothing else running); one benchmark at a time.
#
#   bench/run-all.sh                 # everything below, the soak included (about an hour)
#   bench/run-all.sh --quick         # shorter runs, one round each, no soak (about ten
#                                    # minutes): a check that all of it works, not figures
#   (both durations estimated from the parts' settings, the build aside)
#   bench/run-all.sh --no-build --only throughput,fsync
#   OUT=/tmp/try bench/run-all.sh --quick
#
# Options: --quick; --no-build (use the binaries in target/release as they are); --only
# LIST (comma-separated names of the benchmarks below); --force (write into an OUT that
# already holds files). Environment: OUT (the results folder), MACHINE (bench/machine.sh),
# RECORDINGS (the recorded sets for eval; default /work/recordings), GP_FLOOR_C (the floor
# kernel's C source; default ../shared/bench/gp_floor.c beside the checkout), PY (the Python
# with river; default .venv/bin/python).
#
# Run here, each into OUT/<name>/:
#   criterion        cargo bench gp_step and detectors (GP mean, step, batch; detector rates)
#   gp_floor         the GP mean against the C floor kernel (skipped without GP_FLOOR_C or cc)
#   replay_ratio     batched GP replay against a model-free replay of 60,000 steps
#   throughput       daemon steps per CPU-second, publish-to-alarm latency, batch size (jq, bc, curl)
#   fsync            fdatasync of one appended line in the temporary directory
#   incident_spans   the figures behind the incident defaults
#   fleet            a two-daemon fleet's split and failover
#   soak             30 minutes at half capacity, resident memory (not with --quick)
#   detectors        river's rates and KSWIN against river (skipped unless PY imports river)
#   eval             the held-out evaluation (skipped unless RECORDINGS holds the sets)
# Not run here (by hand, each folder's README says how): bench/gpytorch (a torch venv, hours),
# bench/http_flood (a daemon under `ulimit -n 512`), bench/gym_reference (test fixtures, not a
# benchmark), bench/agents (policies and recordings).
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
cd "$ROOT"

QUICK=0 BUILD=1 FORCE=0 ONLY=
while [[ $# -gt 0 ]]; do
  case $1 in
    --quick) QUICK=1 ;;
    --no-build) BUILD=0 ;;
    --force) FORCE=1 ;;
    --only) ONLY=,$2,; shift ;;
    --only=*) ONLY=,${1#--only=}, ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
    *) echo "unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done

MACHINE=$(bench/machine.sh)
OUT=${OUT:-$ROOT/bench/results/$(date -u +%F)-$MACHINE}
if [[ -d $OUT && -n $(ls -A "$OUT" 2>/dev/null) && $FORCE == 0 ]]; then
  echo "$OUT already holds results: pass --force, or set OUT" >&2
  exit 2
fi
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
TARGET=${CARGO_TARGET_DIR:-$ROOT/target}
BIN=$TARGET/release/envdrift
PY=${PY:-$ROOT/.venv/bin/python}
RECORDINGS=${RECORDINGS:-/work/recordings}
GP_FLOOR_C=${GP_FLOOR_C:-$ROOT/../shared/bench/gp_floor.c}
MANIFEST=$OUT/manifest.txt
FAILED=()

wanted() { [[ -z $ONLY || $ONLY == *",$1,"* ]]; }
note() { echo "$*" | tee -a "$MANIFEST"; }
skip() { note "skipped $1: $2"; }
# run NAME COMMAND...: runs one benchmark (a command or a function of this script, stopping
# at its first failing command) with its output in OUT/NAME/NAME.txt; a failure is noted and
# the next benchmark runs.
run() {
  local name=$1 rc; shift
  mkdir -p "$OUT/$name"
  note "$(date -u +%FT%TZ) $name (load $(cut -d' ' -f1-3 /proc/loadavg))"
  set +e
  (set -e; "$@") 2>&1 | tee "$OUT/$name/$name.txt"
  rc=${PIPESTATUS[0]}
  set -e
  if [[ $rc == 0 ]]; then
    note "$(date -u +%FT%TZ) $name done"
  else
    note "$(date -u +%FT%TZ) $name FAILED with status $rc (see $name/$name.txt)"
    FAILED+=("$name")
  fi
}

{
  echo "# bench/run-all.sh$([[ $QUICK == 1 ]] && echo " --quick") on $MACHINE"
  echo "# commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)$(git diff --quiet HEAD 2>/dev/null || echo ' (with local changes)')"
  echo "# $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//'), started $(date -u +%FT%TZ)"
} >"$MANIFEST"

if [[ $BUILD == 1 ]]; then
  cargo build --release --bin envdrift --example synthetic_model
fi
[[ -x $BIN ]] || note "warning: no $BIN (cargo build --release --bin envdrift --example" \
  "synthetic_model); the benchmarks that run it will fail"

# --- criterion: benches/gp_step.rs and benches/detectors.rs --------------------------------
criterion() {
  local times=(--warm-up-time 1 --measurement-time 3)
  [[ $QUICK == 1 ]] && times=(--warm-up-time 0.5 --measurement-time 1)
  cargo bench --no-default-features --bench gp_step -- "${times[@]}"
  cargo bench --no-default-features --bench detectors -- "${times[@]}"
}
wanted criterion && run criterion criterion

# --- gp_floor: needs the floor kernel's C source, outside this repository --------------------
if wanted gp_floor; then
  if [[ -f $GP_FLOOR_C ]] && command -v cc >/dev/null; then
    run gp_floor bash bench/gp_floor/gp_floor.sh "$GP_FLOOR_C"
  else
    skip gp_floor "no $GP_FLOOR_C (set GP_FLOOR_C) or no cc"
  fi
fi

# --- replay_ratio ------------------------------------------------------------------------------
if wanted replay_ratio; then
  run replay_ratio python3 bench/replay_ratio/replay_ratio.py --bin "$BIN" \
    --repeat "$([[ $QUICK == 1 ]] && echo 3 || echo 21)"
fi

# --- throughput: the daemon's goals -----------------------------------------------------------
# One throughput.sh call per line of settings; every call's JSON lines are appended to the
# group's file with the call's settings and round as "run".
throughput_group() { # FILE ROUNDS SETTINGS...  (each SETTINGS a string of VAR=value words)
  local file=$1 rounds=$2; shift 2
  local r s tmp
  tmp=$(mktemp)
  for r in $(seq 1 "$rounds"); do
    for s in "$@"; do
      echo "## round $r: $s"
      # shellcheck disable=SC2086  # $s is the words VAR=value, split on purpose
      env $s OUT="$tmp" BIN="$BIN" bench/throughput/throughput.sh
      jq -c --arg run "round $r: $s" '. + {run: $run}' "$tmp" >>"$OUT/throughput/$file"
    done
  done
  rm -f "$tmp"
}
throughput() {
  local rounds=3 d=15
  [[ $QUICK == 1 ]] && rounds=1 d=5
  # Per daemon CPU-second, 1,000 agents, paced at about half of each mode's capacity, then unpaced.
  throughput_group cpu.jsonl "$rounds" \
    "AGENTS=1000 MODES=binary RATE=800000 DURATION=$d" \
    "AGENTS=1000 MODES=step RATE=100000 DURATION=$d" \
    "AGENTS=1000 MODES=step-array RATE=400000 DURATION=$d"
  # Publish-to-alarm latency, paced runs only.
  throughput_group latency.jsonl "$rounds" \
    "AGENTS=1000 MODES=binary RATE=350000 DURATION=$d UNPACED=0" \
    "AGENTS=1000 MODES=step RATE=60000 DURATION=$d UNPACED=0" \
    "AGENTS=1 MODES=binary RATE=5000 DURATION=$d UNPACED=0" \
    "AGENTS=1 MODES=step RATE=5000 DURATION=$d UNPACED=0"
  # One agent's binary latency against the batch size.
  throughput_group onebatch.jsonl "$rounds" \
    "BATCH=10 AGENTS=1 MODES=binary RATE=5000 DURATION=$d UNPACED=0" \
    "BATCH=100 AGENTS=1 MODES=binary RATE=5000 DURATION=$d UNPACED=0"
}
wanted throughput && run throughput throughput

# --- fsync, incident_spans ---------------------------------------------------------------------
wanted fsync && run fsync python3 bench/fsync/fsync_latency.py
wanted incident_spans && run incident_spans bash bench/incident_spans/incident_spans.sh "$BIN"

# --- fleet ---------------------------------------------------------------------------------------
if wanted fleet; then
  run fleet python3 bench/fleet/failover.py --bin "$BIN" --out "$OUT/fleet/failover.json" \
    --kills "$([[ $QUICK == 1 ]] && echo 1 || echo 3)"
fi

# --- soak ----------------------------------------------------------------------------------------
if wanted soak; then
  if [[ $QUICK == 1 ]]; then
    skip soak "--quick (a trial: python3 bench/soak/soak.py --duration 3 --warmup 1 --out /tmp/soak-trial)"
  else
    run soak python3 bench/soak/soak.py --no-build --out "$OUT/soak/soak-$(date -u +%Y-%m-%dT%H%MZ)"
  fi
fi

# --- detectors against river: needs .venv with river==0.26.1 and numpy ------------------------
if wanted detectors; then
  if [[ -x $PY ]] && "$PY" -c 'import river, numpy' 2>/dev/null; then
    detectors() {
      "$PY" bench/detectors/river_rates.py
      "$PY" bench/detectors/kswin_vs_river.py "$BIN"
    }
    run detectors detectors
  else
    skip detectors "$PY cannot import river and numpy (bench/detectors/README.md)"
  fi
fi

# --- eval: needs the recorded sets (bench/agents) ------------------------------------------------
if wanted eval; then
  if compgen -G "$RECORDINGS/holdout/*/manifest.json" >/dev/null; then
    run eval env ENVDRIFT_BIN="$BIN" bash bench/eval/run.sh "$RECORDINGS" "$OUT/eval/holdout" \
      --train-steps 5000 --inducing 50 --max-iters 300
  else
    skip eval "no recorded sets under $RECORDINGS/holdout (bench/agents/README.md; set RECORDINGS)"
  fi
fi

note "finished $(date -u +%FT%TZ); results in $OUT"
if [[ ${#FAILED[@]} -gt 0 ]]; then
  note "failed: ${FAILED[*]}"
  exit 1
fi
