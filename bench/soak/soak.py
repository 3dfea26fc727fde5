#!/usr/bin/env python3
"""Soak benchmark (issue 11; docs/performance.md, "Soak"): 1,000 agents at half of the daemon's
capacity for a long time, with the daemon's resident memory sampled every minute.

    python3 bench/soak/soak.py                      # build, measure capacity, 30 min soak
    python3 bench/soak/soak.py --duration 3 --warmup 1 --out /tmp/soak-trial   # a trial
    python3 bench/soak/soak.py --rate 100000        # skip the capacity run

What it does, all on 127.0.0.1 (Zenoh multicast scouting off, explicit endpoints):

1. `cargo build --release --bin envdrift --example synthetic_model` (skip with --no-build).
2. Capacity, unless --rate is given: a fresh `envdrift serve` with one GPAction monitor (a
   synthetic 100-inducing-point model of Pendulum size, ADWIN, as bench/throughput/throughput.sh) and
   `envdrift loadgen` unpaced (as fast as it sends) with the same agent count and mode for
   --capacity-seconds; capacity is the daemon's own `envdrift_steps_total` rate between 25% and
   90% of that run (bench/throughput/throughput.sh's rule). The soak rate is half of it.
3. The soak, on another fresh daemon: one loadgen process paced at the soak rate for
   --duration minutes (no drift). Every --sample-every seconds (60) the daemon's VmRSS and
   VmHWM (/proc/PID/status) and its /metrics counters are recorded.
4. After loadgen ends and the daemon's queue has drained: steps sent (loadgen's report) against
   processed (`envdrift_steps_total`), dropped and rejected messages.

The verdict: the RSS sample at --warmup minutes (5) is the post-warm-up value; every later
sample must lie within --tolerance (5%) of it. Warm-up covers the daemon's start, every agent's
first message (its slot, pipeline and metric series) and the fill of bounded buffers (the
detectors' windows, the in-memory alarm ring).

Writes OUT.json (settings, capacity, samples, totals, verdict) and OUT.csv (one row per
sample); OUT defaults to bench/results/<UTC date>-<machine>/soak/soak-<UTC time> (the machine
from bench/machine.sh). Exit status 0 when RSS held and every
step sent was processed, 1 otherwise, 2 on a setup failure. Python standard library only.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def status_kib(pid: int, field: str) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/{pid}/status")


METRIC_LINE = re.compile(r"^([a-zA-Z_:][a-zA-Z0-9_:]*)(\{[^}]*\})?\s+(\S+)")


def metric_sums(port: int) -> dict[str, float]:
    """Each metric family's samples summed over their labels."""
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10) as r:
        text = r.read().decode()
    sums: dict[str, float] = {}
    for line in text.splitlines():
        m = METRIC_LINE.match(line)
        if m and not line.startswith("#"):
            try:
                sums[m.group(1)] = sums.get(m.group(1), 0.0) + float(m.group(3))
            except ValueError:
                pass
    return sums


def counter(sums: dict[str, float], name: str) -> int:
    return int(sums.get(name, 0.0))


def slope(points: list[tuple[float, float]]) -> float | None:
    if len(points) < 2:
        return None
    n = len(points)
    mx = sum(x for x, _ in points) / n
    my = sum(y for _, y in points) / n
    sxx = sum((x - mx) ** 2 for x, _ in points)
    return sum((x - mx) * (y - my) for x, y in points) / sxx if sxx else None


class Daemon:
    """`envdrift serve` on free loopback ports with the soak's configuration."""

    def __init__(self, binary: Path, model: Path, work: Path, agents: int,
                 alarm_memory: int | None = None):
        self.zport, self.hport = free_port(), free_port()
        self.work = work
        config = work / "envdrift.toml"
        config.write_text(
            f"""[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:{self.zport}"]
connect = []

[http]
listen = "127.0.0.1:{self.hport}"

[alarms]
log = "{work}/alarms.jsonl"
{f"memory = {alarm_memory}" if alarm_memory else ""}

[limits]
max_agents = {max(agents + 100, 2 * agents)}

[[monitor]]
name = "gp-action"
agents = ["soak-*"]
model = "{model}"
detector = {{ kind = "adwin", delta = 0.002 }}
"""
        )
        (work / "alarms.jsonl").unlink(missing_ok=True)
        self.log = open(work / "daemon.log", "w")
        env = dict(os.environ, RUST_LOG="warn")
        self.proc = subprocess.Popen(
            [str(binary), "serve", "--config", str(config)],
            stdout=self.log,
            stderr=subprocess.STDOUT,
            env=env,
        )
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                break
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{self.hport}/readyz", timeout=2)
                return
            except OSError:
                time.sleep(0.2)
        self.stop()
        raise RuntimeError("the daemon did not become ready:\n" + (work / "daemon.log").read_text())

    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zport}"

    def metrics(self) -> dict[str, float]:
        return metric_sums(self.hport)

    def rss(self) -> tuple[int, int]:
        return status_kib(self.proc.pid, "VmRSS"), status_kib(self.proc.pid, "VmHWM")

    def drained(self, timeout: float = 300.0) -> dict[str, float]:
        """Metrics once envdrift_steps_total has stopped moving for 2 s (queue empty)."""
        prev, deadline = -1, time.monotonic() + timeout
        while True:
            m = self.metrics()
            cur = counter(m, "envdrift_steps_total")
            if cur == prev or time.monotonic() > deadline:
                return m
            prev = cur
            time.sleep(2)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


def loadgen(binary: Path, daemon: Daemon, args, rate: float, seconds: float, name: str, out: Path):
    cmd = [
        str(binary), "loadgen", "--connect", daemon.endpoint(), "--agents", str(args.agents),
        "--rate", str(rate), "--duration", str(seconds), "--name", name, "--mode", args.mode,
        "--batch", str(args.batch), "--linger", "2", "--json",
    ]
    return subprocess.Popen(cmd, stdout=open(out, "w"), stderr=open(str(out) + ".log", "w"))


def finish(proc, out: Path) -> dict:
    if proc.wait() != 0:
        raise RuntimeError(f"loadgen failed:\n{Path(str(out) + '.log').read_text()}")
    return json.loads(out.read_text())


def measure_capacity(args, binary: Path, model: Path, work: Path) -> dict:
    d = Daemon(binary, model, work, args.agents)
    try:
        secs = args.capacity_seconds
        lg = loadgen(binary, d, args, 0, secs, "soak-cap", work / "capacity.json")
        time.sleep(1 + 0.25 * secs)  # 1 s: loadgen's subscribers matching
        t1, s1 = time.monotonic(), counter(d.metrics(), "envdrift_steps_total")
        time.sleep(0.65 * secs)
        t2, s2 = time.monotonic(), counter(d.metrics(), "envdrift_steps_total")
        report = finish(lg, work / "capacity.json")
        # No waiting for the backlog: this daemon is stopped, the soak gets a fresh one.
        return {
            "seconds": secs,
            "daemon_steps_per_second": (s2 - s1) / (t2 - t1),
            "sender_steps_per_second": report["steps_per_second"],
            "sent": report["steps"],
            "dropped_messages": counter(d.metrics(), "envdrift_dropped_messages_total"),
        }
    finally:
        d.stop()


def sample(d: Daemon, start: float) -> dict:
    rss, hwm = d.rss()
    m = d.metrics()
    return {
        "minute": round((time.monotonic() - start) / 60, 3),
        "rss_kib": rss,
        "hwm_kib": hwm,
        "steps": counter(m, "envdrift_steps_total"),
        "dropped_messages": counter(m, "envdrift_dropped_messages_total"),
        "rejected_messages": counter(m, "envdrift_rejected_messages_total"),
        "alarms": counter(m, "envdrift_alarms_total"),
        "active_agents": counter(m, "envdrift_active_agents"),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=30, help="soak minutes (30)")
    p.add_argument("--agents", type=int, default=1000)
    p.add_argument("--rate", type=float, default=None,
                   help="aggregate steps/s; default: half of the capacity measured first")
    p.add_argument("--capacity-seconds", type=float, default=20)
    p.add_argument("--mode", default="binary", choices=["binary", "step", "state-action"])
    p.add_argument("--batch", type=int, default=100, help="steps per binary batch (100)")
    p.add_argument("--sample-every", type=float, default=60, help="seconds between samples")
    p.add_argument("--warmup", type=float, default=5,
                   help="minutes; the first sample at or after it is the reference RSS (5)")
    p.add_argument("--tolerance", type=float, default=0.05, help="allowed RSS drift (0.05)")
    p.add_argument("--model", type=Path, default=None,
                   help="a GPAction model of the simulated Pendulum to serve instead of the "
                        "synthetic one (a fitted model raises few alarms; the synthetic one, "
                        "fitted to nothing, hundreds per second)")
    p.add_argument("--alarm-memory", type=int, default=None,
                   help="alarms.memory: alarms and incidents kept in memory (the daemon's "
                        "default 100,000 takes hours to fill at a fitted model's alarm rate, "
                        "and RSS grows until it has; a small one makes the warm-up fill it)")
    p.add_argument("--no-build", action="store_true")
    p.add_argument("--profile", default="release", choices=["release", "debug"],
                   help="which build to run (debug: only to try the script quickly)")
    p.add_argument("--out", type=Path, default=None, help="output path without suffix")
    args = p.parse_args()

    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    prof = target / args.profile
    binary, example = prof / "envdrift", prof / "examples/synthetic_model"
    if not args.no_build:
        release = ["--release"] if args.profile == "release" else []
        subprocess.run(["cargo", "build", *release, "--bin", "envdrift", "--example",
                        "synthetic_model"], cwd=ROOT, check=True)
    for f in (binary, example):
        if not f.is_file():
            print(f"missing {f}: cargo build --release --bin envdrift --example synthetic_model",
                  file=sys.stderr)
            return 2
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%dT%H%MZ")
    machine = subprocess.run(["bash", str(ROOT / "bench" / "machine.sh")], capture_output=True,
                             text=True, check=True).stdout.strip()
    out = args.out or ROOT / f"bench/results/{stamp[:10]}-{machine}/soak/soak-{stamp}"
    out.parent.mkdir(parents=True, exist_ok=True)

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if args.model is not None:
            model = args.model.resolve()
        else:
            model = work / "pendulum-gp-action-100.envdrift"
            subprocess.run([str(example), "gp-action", "3", "1", "100", "0", str(model)],
                           check=True, stdout=subprocess.DEVNULL)
        result = {
            "started": stamp,
            "cores": os.cpu_count(),
            "load_at_start": open("/proc/loadavg").read().split()[:3],
            "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        }
        if args.rate is None:
            cap = measure_capacity(args, binary, model, work)
            result["capacity"] = cap
            rate = cap["daemon_steps_per_second"] / 2
            print(f"capacity: daemon {cap['daemon_steps_per_second']:.0f} steps/s (sender "
                  f"{cap['sender_steps_per_second']:.0f}/s); soak at {rate:.0f} steps/s", flush=True)
        else:
            rate = args.rate
        result["rate"] = rate

        d = Daemon(binary, model, work, args.agents, args.alarm_memory)
        samples = []
        try:
            rss0, _ = d.rss()
            result["rss_kib_before_agents"] = rss0
            seconds = args.duration * 60
            lg = loadgen(binary, d, args, rate, seconds, "soak", work / "soak.json")
            start = time.monotonic()
            n = 0
            while lg.poll() is None:
                n += 1
                wake = start + n * args.sample_every
                while lg.poll() is None and time.monotonic() < wake:
                    time.sleep(min(1.0, max(0.0, wake - time.monotonic())))
                if time.monotonic() >= wake - 0.5:
                    s = sample(d, start)
                    samples.append(s)
                    print(f"minute {s['minute']:6.2f}: RSS {s['rss_kib']} KiB (hwm {s['hwm_kib']}),"
                          f" steps {s['steps']}, dropped {s['dropped_messages']},"
                          f" rejected {s['rejected_messages']}, alarms {s['alarms']}", flush=True)
            report = finish(lg, work / "soak.json")
            m = d.drained()
            final = sample(d, start)
        finally:
            d.stop()

    sent, processed = report["steps"], counter(m, "envdrift_steps_total")
    post = [s for s in samples if s["minute"] >= args.warmup - 1e-9]
    verdict: dict = {"warmup_minutes": args.warmup, "tolerance": args.tolerance}
    if post:
        ref = post[0]["rss_kib"]
        dev = [s["rss_kib"] / ref - 1 for s in post]
        verdict.update({
            "reference_minute": post[0]["minute"],
            "reference_rss_kib": ref,
            "min_rss_kib": min(s["rss_kib"] for s in post),
            "max_rss_kib": max(s["rss_kib"] for s in post),
            "max_deviation": max(dev, key=abs),
            "rss_held": all(abs(x) <= args.tolerance for x in dev),
            "samples_after_warmup": len(post),
            # Least-squares slope of RSS over the samples after the warm-up: a leak shows
            # as a steady climb, allocator churn as noise around a flat line.
            "rss_slope_kib_per_minute": slope([(s["minute"], s["rss_kib"]) for s in post]),
        })
    else:
        verdict.update({"rss_held": False, "samples_after_warmup": 0,
                        "note": "no sample after the warm-up: run longer or shorten --warmup"})
    totals = {
        "sent": sent,
        "processed": processed,
        "sent_per_second": report["steps_per_second"],
        "messages_sent": report["messages"],
        "dropped_messages": counter(m, "envdrift_dropped_messages_total"),
        "rejected_messages": counter(m, "envdrift_rejected_messages_total"),
        "alarms": counter(m, "envdrift_alarms_total"),
        "alarm_latency": report["latency"],
        "rss_kib_end": final["rss_kib"],
        "hwm_kib_end": final["hwm_kib"],
    }
    result.update({"samples": samples, "totals": totals, "verdict": verdict,
                   "load_at_end": open("/proc/loadavg").read().split()[:3]})
    Path(str(out) + ".json").write_text(json.dumps(result, indent=2) + "\n")
    with open(str(out) + ".csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(samples[0]) if samples else ["minute"])
        w.writeheader()
        w.writerows(samples)

    print(f"soak: {args.agents} agents, {rate:.0f} steps/s ({args.mode}), {args.duration:g} min")
    print(f"steps: sent {sent}, processed {processed} ({processed - sent:+d}); dropped messages "
          f"{totals['dropped_messages']}, rejected {totals['rejected_messages']}; alarms "
          f"{totals['alarms']}")
    if post:
        print(f"RSS after warm-up (from minute {verdict['reference_minute']:.2f}): "
              f"{verdict['reference_rss_kib']} KiB, range {verdict['min_rss_kib']} to "
              f"{verdict['max_rss_kib']} KiB, max deviation {100 * verdict['max_deviation']:+.2f}%"
              f" -> {'within' if verdict['rss_held'] else 'OUTSIDE'} "
              f"{100 * args.tolerance:g}%; slope {verdict['rss_slope_kib_per_minute']} KiB/min")
    else:
        print(verdict["note"])
    print(f"wrote {out}.json and {out}.csv")
    return 0 if verdict["rss_held"] and processed == sent else 1


if __name__ == "__main__":
    try:
        sys.exit(main())
    except (RuntimeError, subprocess.CalledProcessError, OSError) as e:
        print(f"soak: {e}", file=sys.stderr)
        sys.exit(2)
