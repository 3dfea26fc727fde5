#!/usr/bin/env bash
# Daemon throughput, publish-to-alarm latency and resident memory (docs/performance.md,
# "Daemon throughput"). Runs `envdrift serve` (release build) with one GPAction monitor (a
# synthetic 100-inducing-point model of Pendulum size, ADWIN) and drives it with
# `envdrift loadgen`, all on 127.0.0.1 (Zenoh multicast scouting off).
#
#   bench/throughput/throughput.sh            # 1, 100, 1000 agents; binary and JSON steps
#   AGENTS="1000" MODES="binary" bench/throughput/throughput.sh
#
# For each agent count and mode, on a fresh daemon:
#   1. paced run at RATE steps/s for DURATION s, every agent drifting half way: what the
#      daemon processed (its own envdrift_steps_total), dropped and rejected; the daemon's
#      processing rate and its steps per second of the daemon's own CPU time, measured
#      between 25% and 90% of the run; publish-to-alarm latency;
#      the daemon's VmRSS before any agent and after the run (and VmHWM);
#   2. unpaced run (loadgen as fast as it goes) for DURATION s with other agent names: the
#      processing rate the daemon sustains when saturated, and what it dropped.
# Prints one line per run and a JSON line per run to $OUT (default
# bench/results/<date>-<machine>/throughput/throughput.jsonl, the machine from bench/machine.sh;
# an existing file is overwritten).
#
# Environment: BIN (envdrift binary), EXAMPLE (synthetic_model example binary), RATE
# (default 100000), DURATION (20), BATCH (100: steps per binary message or JSON array),
# AGENTS, MODES (binary step step-array; default binary step), REPEAT (1),
# UNPACED (1; 0 skips the unpaced runs, e.g. for latency alone), SAMPLE (1; 0 skips the two
# mid-run samples of /metrics and the CPU time, so nothing but loadgen touches the daemon
# while it runs: the processing rates then read 0).
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/../.." && pwd)
TARGET=${CARGO_TARGET_DIR:-$ROOT/target}
BIN=${BIN:-$TARGET/release/envdrift}
EXAMPLE=${EXAMPLE:-$TARGET/release/examples/synthetic_model}
RATE=${RATE:-100000}
DURATION=${DURATION:-20}
BATCH=${BATCH:-100}
AGENTS=${AGENTS:-1 100 1000}
MODES=${MODES:-binary step}
REPEAT=${REPEAT:-1}
UNPACED=${UNPACED:-1}
SAMPLE=${SAMPLE:-1}
OUT=${OUT:-$ROOT/bench/results/$(date -u +%F)-$("$ROOT/bench/machine.sh")/throughput/throughput.jsonl}

for f in "$BIN" "$EXAMPLE"; do
  [[ -x $f ]] || { echo "missing $f: cargo build --release --bin envdrift --example synthetic_model" >&2; exit 1; }
done

WORK=$(mktemp -d)
DAEMON_PID=
cleanup() {
  if [[ -n $DAEMON_PID ]]; then kill "$DAEMON_PID" 2>/dev/null || true; wait "$DAEMON_PID" 2>/dev/null || true; fi
  rm -rf "$WORK"
}
trap cleanup EXIT

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }

"$EXAMPLE" gp-action 3 1 100 0 "$WORK/pendulum-gp-action-100.envdrift" >/dev/null

# Sum of a metric family's samples (optionally only those whose labels contain $2).
metric_sum() {
  curl -sf "http://127.0.0.1:$HPORT/metrics" | awk -v fam="$1" -v f="${2:-}" \
    'index($0, fam "{") == 1 && index($0, f) { s += $NF } END { printf "%.0f\n", s }'
}
# A plain sample's value (0 when absent, as on a daemon without that metric).
metric_val() {
  curl -sf "http://127.0.0.1:$HPORT/metrics" | awk -v name="$1" '$1 == name { v = $2 } END { print v + 0 }'
}
# A histogram's q-quantile in ms, as the upper bound of the first bucket holding that share
# (null when empty or absent): where publish-to-alarm latency goes inside the daemon.
hist_q_ms() { # family q
  curl -sf "http://127.0.0.1:$HPORT/metrics" | awk -v fam="$1_bucket{" -v q="$2" '
    index($0, fam) == 1 { match($0, /le="[^"]*"/); k++; b[k] = substr($0, RSTART + 4, RLENGTH - 5); n[k] = $NF }
    END {
      if (k == 0 || n[k] == 0) { print "null"; exit }
      for (i = 1; i <= k; i++) if (n[i] >= q * n[k]) { if (b[i] == "+Inf") print "null"; else printf "%.3f\n", b[i] * 1000; exit }
    }'
}
rss_kib() { awk '/^VmRSS/ { print $2 }' "/proc/$DAEMON_PID/status"; }
# The daemon's CPU time so far (user + system, all threads), in seconds.
TICKS=$(getconf CLK_TCK)
cpu_s() { awk -v hz="$TICKS" '{ sub(/^.*\) /, ""); printf "%.3f\n", ($12 + $13) / hz }' "/proc/$DAEMON_PID/stat"; }
hwm_kib() { awk '/^VmHWM/ { print $2 }' "/proc/$DAEMON_PID/status"; }

start_daemon() {
  ZPORT=$(free_port); HPORT=$(free_port)
  cat >"$WORK/envdrift.toml" <<EOF
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:$ZPORT"]
connect = []

[bus]
prefix = "envdrift"

[http]
listen = "127.0.0.1:$HPORT"

[alarms]
log = "$WORK/alarms.jsonl"

[limits]
max_agents = 2100
ingest_queue = 65536

[[monitor]]
name = "gp-action"
agents = ["pendulum-*"]
model = "$WORK/pendulum-gp-action-100.envdrift"
detector = { kind = "adwin", delta = 0.002 }
EOF
  rm -f "$WORK/alarms.jsonl"
  RUST_LOG=warn "$BIN" serve --config "$WORK/envdrift.toml" >"$WORK/daemon.log" 2>&1 &
  DAEMON_PID=$!
  for _ in $(seq 1 300); do
    curl -sf "http://127.0.0.1:$HPORT/readyz" >/dev/null 2>&1 && return 0
    sleep 0.1
  done
  echo "daemon did not become ready" >&2; cat "$WORK/daemon.log" >&2; exit 1
}

stop_daemon() {
  kill -TERM "$DAEMON_PID"; wait "$DAEMON_PID" || true; DAEMON_PID=
}

# Runs loadgen in the background and samples the daemon's step counter and CPU time at 25%
# and 90% of the run. Sets REPORT (loadgen JSON), PROC_RATE (daemon steps/s between the
# samples) and PER_CPU (steps per second of the daemon's own CPU time between them).
drive() { # name rate drift_at mode_args...
  local name=$1 rate=$2 drift=$3; shift 3
  local drift_args=()
  [[ $drift != none ]] && drift_args=(--drift-at "$drift")
  "$BIN" loadgen --connect "tcp/127.0.0.1:$ZPORT" --agents "$N" --rate "$rate" \
    --duration "$DURATION" --name "$name" "${drift_args[@]}" "$@" --linger 3 --json \
    >"$WORK/report.json" 2>"$WORK/loadgen.log" &
  local lg=$!
  sleep 1 # matching
  local t1 t2 s1 s2 c1 c2
  if [[ $SAMPLE == 1 ]]; then
    sleep "$(echo "$DURATION * 0.25" | bc -l)"
    t1=$(date +%s.%N); s1=$(metric_sum envdrift_steps_total "agent=\"$name-"); c1=$(cpu_s)
    sleep "$(echo "$DURATION * 0.65" | bc -l)"
    t2=$(date +%s.%N); s2=$(metric_sum envdrift_steps_total "agent=\"$name-"); c2=$(cpu_s)
  fi
  wait "$lg" || { cat "$WORK/loadgen.log" >&2; exit 1; }
  REPORT=$(cat "$WORK/report.json")
  if [[ $SAMPLE == 1 ]]; then
    PROC_RATE=$(echo "($s2 - $s1) / ($t2 - $t1)" | bc -l)
    PER_CPU=$(echo "($s2 - $s1) / ($c2 - $c1 + 0.0005)" | bc -l)
  else
    PROC_RATE=0; PER_CPU=0
  fi
  # Wait until the daemon has drained its queue (counter stable for 1 s, at most 120 s).
  local prev=-1 cur
  for _ in $(seq 1 120); do
    cur=$(metric_sum envdrift_steps_total "agent=\"$name-")
    [[ $cur == "$prev" ]] && break
    prev=$cur; sleep 1
  done
  PROCESSED=$cur
}

mkdir -p "$(dirname "$OUT")"
: >"$OUT"
echo "# $(date -u +%FT%TZ) $(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg); rate $RATE, ${DURATION}s, batch $BATCH"
for rep in $(seq 1 "$REPEAT"); do
for N in $AGENTS; do
for MODE in $MODES; do
  mode_args=(--mode "$MODE")
  [[ $MODE == binary || $MODE == step-array ]] && mode_args+=(--batch "$BATCH")
  start_daemon
  sleep 1
  RSS0=$(rss_kib)
  # Half way through each agent's run.
  DRIFT=$(( RATE * DURATION / N / 2 ))
  drive "pendulum-p" "$RATE" "$DRIFT" "${mode_args[@]}"
  RSS1=$(rss_kib); HWM1=$(hwm_kib)
  DROPPED=$(metric_sum envdrift_dropped_messages_total)
  REJECTED=$(metric_sum envdrift_rejected_messages_total)
  P_REPORT=$REPORT; P_RATE=$PROC_RATE; P_PROCESSED=$PROCESSED; P_DROPPED=$DROPPED; P_CPU=$PER_CPU
  # Inside the daemon during the paced run: the ingest queue's wait and the alarm log's
  # group commits (zeros and nulls from a daemon that does not export them).
  DAEMON=$(jq -c -n --argjson w50 "$(hist_q_ms envdrift_ingest_wait_seconds 0.5)" \
    --argjson w99 "$(hist_q_ms envdrift_ingest_wait_seconds 0.99)" \
    --argjson c99 "$(hist_q_ms envdrift_alarm_log_commit_seconds 0.99)" \
    --argjson pub99 "$(hist_q_ms envdrift_alarm_publish_seconds 0.99)" \
    --argjson d50 "$(hist_q_ms envdrift_alarm_delay_seconds 0.5)" \
    --argjson d99 "$(hist_q_ms envdrift_alarm_delay_seconds 0.99)" \
    --argjson commits "$(metric_val envdrift_alarm_log_commits_total)" \
    --argjson full "$(metric_val envdrift_alarm_queue_full_total)" \
    --argjson logged "$(metric_sum envdrift_alarms_total)" \
    '{ingest_wait_p50_ms_le: $w50, ingest_wait_p99_ms_le: $w99, alarms: $logged,
      log_commits: $commits, commit_p99_ms_le: $c99, publish_p99_ms_le: $pub99,
      delay_p50_ms_le: $d50, delay_p99_ms_le: $d99, alarm_queue_full: $full}')
  if [[ $UNPACED == 1 ]]; then
    drive "pendulum-u" 0 none "${mode_args[@]}"
  else
    REPORT='{"steps": 0, "steps_per_second": 0}'; PROC_RATE=0; PROCESSED=0; PER_CPU=0
  fi
  U_DROPPED=$(( $(metric_sum envdrift_dropped_messages_total) - DROPPED ))
  HWM2=$(hwm_kib)
  stop_daemon
  jq -c -n --argjson p "$P_REPORT" --argjson u "$REPORT" \
    --arg n "$N" --arg mode "$MODE" --arg rep "$rep" \
    --arg prate "$P_RATE" --arg pproc "$P_PROCESSED" --arg pdrop "$P_DROPPED" \
    --arg urate "$PROC_RATE" --arg uproc "$PROCESSED" --arg udrop "$U_DROPPED" \
    --arg pcpu "$P_CPU" --arg ucpu "$PER_CPU" \
    --argjson daemon "$DAEMON" --arg rej "$REJECTED" --arg rss0 "$RSS0" --arg rss1 "$RSS1" --arg hwm1 "$HWM1" --arg hwm2 "$HWM2" \
    '{agents: ($n|tonumber), mode: $mode, rep: ($rep|tonumber),
      paced: {sent: $p.steps, processed: ($pproc|tonumber), dropped: ($pdrop|tonumber),
              rejected: ($rej|tonumber), sent_per_s: $p.steps_per_second,
              processed_per_s: ($prate|tonumber), per_cpu_s: ($pcpu|tonumber),
              alarms: $p.alarms, latency: $p.latency,
              to_raise: $p.to_raise, after_raise: $p.after_raise,
              daemon: $daemon},
      unpaced: {sent: $u.steps, processed: ($uproc|tonumber), dropped_messages: ($udrop|tonumber),
                sent_per_s: $u.steps_per_second, processed_per_s: ($urate|tonumber),
                per_cpu_s: ($ucpu|tonumber)},
      rss_kib: {before: ($rss0|tonumber), after_paced: ($rss1|tonumber),
                hwm_paced: ($hwm1|tonumber), hwm_unpaced: ($hwm2|tonumber)}}' | tee -a "$OUT" |
  jq -r '"\(.agents) agents \(.mode): paced sent \(.paced.sent) processed \(.paced.processed) dropped \(.paced.dropped) rejected \(.paced.rejected), daemon \(.paced.processed_per_s|floor)/s (\(.paced.per_cpu_s|floor) per daemon CPU-s); alarms \(.paced.alarms) latency p50 \(.paced.latency.p50_ms) p99 \(.paced.latency.p99_ms) ms [put to raised p50 \(.paced.to_raise.p50_ms) p99 \(.paced.to_raise.p99_ms), raised to received p50 \(.paced.after_raise.p50_ms) p99 \(.paced.after_raise.p99_ms)] (ingest wait p50 <= \(.paced.daemon.ingest_wait_p50_ms_le) p99 <= \(.paced.daemon.ingest_wait_p99_ms_le) ms, \(.paced.daemon.alarms) alarms in \(.paced.daemon.log_commits) commits, commit p99 <= \(.paced.daemon.commit_p99_ms_le) ms, publishing a group p99 <= \(.paced.daemon.publish_p99_ms_le) ms, raised to published p50 <= \(.paced.daemon.delay_p50_ms_le) p99 <= \(.paced.daemon.delay_p99_ms_le) ms, writer queue full \(.paced.daemon.alarm_queue_full) times); unpaced sent \(.unpaced.sent_per_s|floor)/s daemon \(.unpaced.processed_per_s|floor)/s (\(.unpaced.per_cpu_s|floor) per daemon CPU-s) dropped msgs \(.unpaced.dropped_messages); RSS \(.rss_kib.before) -> \(.rss_kib.after_paced) KiB (hwm \(.rss_kib.hwm_paced), unpaced hwm \(.rss_kib.hwm_unpaced))"'
done
done
done
echo "# load $(cut -d' ' -f1-3 /proc/loadavg) at the end"
