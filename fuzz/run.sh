#!/usr/bin/env bash
# Builds and runs the fuzz targets (docs/fuzzing.md) with libFuzzer on the stable toolchain:
# rustc inserts SanitizerCoverage counters (the RUSTFLAGS below, what cargo-fuzz passes with
# `--sanitizer none`), libfuzzer-sys links the engine. No cargo subcommand, no nightly.
#
#   fuzz/run.sh build                  # build every target (release, debug assertions on)
#   fuzz/run.sh bounded [RUNS]         # every target RUNS inputs (default 20000) from the
#                                      # committed seeds, fixed seed; non-zero on any crash
#   fuzz/run.sh long [RUNS]            # every target RUNS inputs (default 10^7) on a kept
#                                      # corpus (fuzz/target/corpus/), one at a time; a summary
#   fuzz/run.sh one TARGET [ARGS...]   # one target, libFuzzer's own arguments (a crash file
#                                      # as ARGS re-runs that input)
#
# Environment: FUZZ_TARGET_DIR (default fuzz/target: never the root build's target dir, since
# the instrumentation flags would rebuild it), TARGETS (default: all), FUZZ_SEED (bounded: 1).
set -euo pipefail
FUZZ=$(cd "$(dirname "$0")" && pwd)
cd "$FUZZ"
# The root build's target dir must not be shared: the flags differ, and a parallel root
# build would wait on (or invalidate) this one.
unset CARGO_TARGET_DIR
TGT=${FUZZ_TARGET_DIR:-$FUZZ/target}
HOST=$(rustc -vV | sed -n 's/^host: //p')
BIN=$TGT/$HOST/release
ALL="json_state json_action json_steps binary_steps config model checkpoint"
TARGETS=${TARGETS:-$ALL}

# `--target` keeps RUSTFLAGS off build scripts and proc macros (they run in the compiler and
# must not be instrumented).
build() {
  RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing" \
    cargo build --release --target "$HOST" --target-dir "$TGT" --bins
}

dict_of() {
  case $1 in
    json_*) echo "-dict=$FUZZ/dict/json.dict" ;;
    config) echo "-dict=$FUZZ/dict/toml.dict" ;;
    *) ;;
  esac
}

# One target on a corpus dir; crashes go to fuzz/artifacts/TARGET/. Exit status: libFuzzer's
# (0 clean, 77 crash or failed assertion, 78 timeout, other: out of memory, signal).
fuzz() { # target corpus_dir log args...
  local t=$1 corpus=$2 log=$3; shift 3
  mkdir -p "$FUZZ/artifacts/$t"
  # shellcheck disable=SC2046
  "$BIN/$t" "$corpus" $(dict_of "$t") -artifact_prefix="$FUZZ/artifacts/$t/" \
    -error_exitcode=77 -timeout_exitcode=78 -timeout=10 -rss_limit_mb=2048 \
    -print_final_stats=1 "$@" >"$log" 2>&1
}

# The figures of one run, from libFuzzer's log.
summary() { # target log times
  local t=$1 log=$2 secs=$3
  local runs cov ft corpus rate
  runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
  cov=$(grep -oE 'cov: [0-9]+' "$log" | tail -1 | cut -d' ' -f2)
  ft=$(grep -oE 'ft: [0-9]+' "$log" | tail -1 | cut -d' ' -f2)
  corpus=$(grep -oE 'corp: [0-9]+/[0-9]+[bKM]?b?' "$log" | tail -1 | cut -d' ' -f2)
  printf '%-13s runs %-9s %7s exec/s  cov %-5s ft %-6s corpus %-12s %s\n' \
    "$t" "${runs:-?}" "${rate:-?}" "${cov:-?}" "${ft:-?}" "${corpus:-?}" "$secs"
}

run_all() { # mode runs
  local mode=$1 runs=$2 failed=0
  mkdir -p "$TGT/logs"
  for t in $TARGETS; do
    local corpus log rc=0 args=(-runs="$runs")
    log=$TGT/logs/$mode-$t.log
    if [[ $mode == bounded ]]; then
      # A scratch copy: the committed seeds stay as they are.
      corpus=$(mktemp -d)
      cp "$FUZZ/corpus/$t/"* "$corpus/"
      args+=(-seed="${FUZZ_SEED:-1}")
    else
      corpus=$TGT/corpus/$t
      mkdir -p "$corpus"
      [[ -n $(ls -A "$corpus") ]] || cp "$FUZZ/corpus/$t/"* "$corpus/"
    fi
    # Wall and CPU seconds: on a shared machine the wall time says more about the load.
    local TIMEFORMAT='%R s wall, %U s user + %S s sys'
    { time fuzz "$t" "$corpus" "$log" "${args[@]}" || rc=$?; } 2>"$log.time"
    [[ $mode == bounded ]] && rm -rf "$corpus"
    summary "$t" "$log" "$(cat "$log.time")"
    if [[ $rc != 0 ]]; then
      echo "$t: libFuzzer exited $rc; the input is in fuzz/artifacts/$t/, the log in $log:" >&2
      grep -E 'panicked|ERROR|SUMMARY|Test unit written' "$log" | head -20 >&2
      failed=1
    fi
  done
  return $failed
}

case ${1:-bounded} in
  build) build ;;
  bounded) build; run_all bounded "${2:-20000}" ;;
  long) build; run_all long "${2:-10000000}" ;;
  one) shift; t=$1; shift; build >&2
       # shellcheck disable=SC2046
       exec "$BIN/$t" $(dict_of "$t") -artifact_prefix="$FUZZ/artifacts/$t/" "$@" ;;
  *) echo "usage: fuzz/run.sh build | bounded [RUNS] | long [RUNS] | one TARGET [ARGS...]" >&2; exit 2 ;;
esac
