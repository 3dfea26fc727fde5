#!/usr/bin/env python3
"""A fleet behind a router on loopback (issue 12's goals): how the ingest splits between two
daemons, and how long a failover takes after a SIGKILL.

    python3 bench/fleet/failover.py [--bin target/release/envdrift] [--agents 2000]
        [--rate 6000] [--kills 3] [--out bench/results/<UTC date>-<machine>/fleet/failover.json]

1. `envdrift router` on 127.0.0.1, two `envdrift serve` in client mode in one fleet (members
   d-1, d-2; one AveStepRew-100 monitor for every agent), multicast scouting off everywhere.
2. `envdrift loadgen` (binary, one step per message) drives --agents agents at --rate steps/s
   through the router; each daemon's share is read from its own /metrics
   (`envdrift_steps_total`, `envdrift_active_agents`).
3. Failover, --kills times, under that load: SIGKILL d-2, then poll d-1 every 10 ms until its
   /fleet shows one member (membership) and until it watches every agent (takeover: each
   moved agent's next message was scored there); then restart d-2 and wait until the fleet
   is whole again (and d-1 has released d-2's agents).

Prints and writes (JSON) the shares and the failover times. Python standard library only.
"""

from __future__ import annotations

import argparse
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


def get(port: int, path: str) -> str:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=10) as r:
        return r.read().decode()


def metric_sum(text: str, family: str) -> float:
    total = 0.0
    for line in text.splitlines():
        if line.startswith(family + "{") or line.startswith(family + " "):
            total += float(line.rsplit(" ", 1)[1])
    return total


def wait(pred, what: str, timeout: float = 120.0, every: float = 0.05) -> float:
    start = time.monotonic()
    while True:
        try:
            if pred():
                return time.monotonic()
        except OSError:
            pass
        if time.monotonic() - start > timeout:
            sys.exit(f"timed out waiting for {what}")
        time.sleep(every)


class Fleet:
    def __init__(self, binary: str, agents: int, dir: Path) -> None:
        self.binary, self.agents, self.dir = binary, agents, dir
        self.router_port = free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("ENVDRIFT_")}
        env["ENVDRIFT_LOG"] = "warn"
        self.env = env
        self.router = subprocess.Popen(
            [binary, "router", "--listen", f"tcp/127.0.0.1:{self.router_port}"],
            env=env, stdout=subprocess.DEVNULL, stderr=open(dir / "router.log", "w"))
        self.http = {"d-1": free_port(), "d-2": free_port()}
        self.procs: dict = {}

    def start(self, member: str) -> None:
        cfg = self.dir / f"{member}.toml"
        cfg.write_text(f"""
[zenoh]
mode = "client"
listen = []
connect = ["tcp/127.0.0.1:{self.router_port}"]
[http]
listen = "127.0.0.1:{self.http[member]}"
[alarms]
log = "{self.dir}/{member}-alarms.jsonl"
[checkpoint]
enabled = false
[limits]
max_agents = {self.agents}
[fleet]
name = "bench"
member = "{member}"
[[monitor]]
name = "reward"
agents = ["*"]
avg_reward = {{ window = 100, mu = -150.0, sigma = 80.0 }}
detector = {{ kind = "page-hinkley" }}
""")
        self.procs[member] = subprocess.Popen(
            [self.binary, "serve", "--config", str(cfg)], env=self.env,
            stdout=subprocess.DEVNULL, stderr=open(self.dir / f"{member}.log", "a"))
        wait(lambda: get(self.http[member], "/readyz") and True, f"{member} ready")

    def members(self, member: str) -> int:
        return len(json.loads(get(self.http[member], "/fleet"))["members"])

    def metrics(self, member: str) -> str:
        return get(self.http[member], "/metrics")

    def stop(self) -> None:
        for p in list(self.procs.values()) + [self.router]:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in list(self.procs.values()) + [self.router]:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()


def loadgen(f: Fleet, rate: int, seconds: float) -> subprocess.Popen:
    return subprocess.Popen(
        [f.binary, "loadgen", "--agents", str(f.agents), "--rate", str(rate), "--duration",
         str(seconds), "--mode", "binary", "--batch", "1", "--no-alarms", "--json",
         "--connect", f"tcp/127.0.0.1:{f.router_port}"],
        env=f.env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=str(ROOT / "target" / "release" / "envdrift"))
    ap.add_argument("--agents", type=int, default=2000)
    ap.add_argument("--rate", type=int, default=6000)
    ap.add_argument("--kills", type=int, default=3)
    ap.add_argument("--out", default=None,
                    help="default bench/results/<UTC date>-<machine>/fleet/failover.json")
    a = ap.parse_args()
    if a.out is None:
        machine = subprocess.run(["bash", str(ROOT / "bench" / "machine.sh")], capture_output=True,
                                 text=True, check=True).stdout.strip()
        day = time.strftime("%Y-%m-%d", time.gmtime())
        a.out = str(ROOT / "bench" / "results" / f"{day}-{machine}" / "fleet" / "failover.json")
    dir = Path(tempfile.mkdtemp(prefix="envdrift-fleet-"))
    f = Fleet(a.bin, a.agents, dir)
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True).stdout.strip()
    result: dict = {"agents": a.agents, "rate": a.rate, "binary": a.bin, "commit": commit,
                    "load_average_at_start": os.getloadavg()}
    try:
        f.start("d-1")
        f.start("d-2")
        for m in ("d-1", "d-2"):
            wait(lambda m=m: f.members(m) == 2, "two members")
        # 1. The split: 20 s of load.
        lg = loadgen(f, a.rate, 20)
        report = json.loads(lg.communicate()[0])
        scored = lambda: sum(metric_sum(f.metrics(m), "envdrift_steps_total") for m in ("d-1", "d-2"))
        last = [-1.0]

        def settled() -> bool:
            now, same = scored(), scored() == last[0]
            last[0] = now
            return same

        wait(settled, "the counts to settle", timeout=300, every=1.0)
        shares = {}
        for m in ("d-1", "d-2"):
            t = f.metrics(m)
            shares[m] = {"steps": metric_sum(t, "envdrift_steps_total"),
                         "agents": metric_sum(t, "envdrift_active_agents"),
                         "skipped": metric_sum(t, "envdrift_fleet_skipped_messages_total"),
                         "dropped": metric_sum(t, "envdrift_dropped_messages_total"),
                         "rejected": metric_sum(t, "envdrift_rejected_messages_total")}
            # One step per message (--batch 1): what reached this daemon at all.
            s = shares[m]
            s["received"] = s["steps"] + s["skipped"] + s["dropped"] + s["rejected"]
        total = sum(s["steps"] for s in shares.values())
        result["split"] = {"sent": report["steps"], "scored": total, "members": shares}
        print(f"split: sent {report['steps']}, scored {total:.0f}: " + ", ".join(
            f"{m} {s['steps'] / total:.1%} of the steps, {s['agents']:.0f} agents, received "
            f"{s['received']:.0f} (dropped {s['dropped']:.0f}, rejected {s['rejected']:.0f})"
            for m, s in shares.items()))
        # 2. Failovers under load.
        kills = []
        lg = loadgen(f, a.rate, 40 * a.kills + 30)
        time.sleep(5)
        for k in range(a.kills):
            before = f.metrics("d-1")
            d2_agents = metric_sum(f.metrics("d-2"), "envdrift_active_agents")
            t0 = time.monotonic()
            f.procs["d-2"].send_signal(signal.SIGKILL)
            f.procs["d-2"].wait()
            t_member = wait(lambda: f.members("d-1") == 1, "d-1 sees d-2 gone", every=0.01)
            t_all = wait(lambda: metric_sum(f.metrics("d-1"), "envdrift_active_agents") >= a.agents,
                         "d-1 watches every agent", every=0.01)
            kills.append({"moved_agents": d2_agents, "membership_s": t_member - t0,
                          "takeover_s": t_all - t0})
            print(f"kill {k + 1}: {d2_agents:.0f} agents moved; d-1 saw the death after "
                  f"{t_member - t0:.3f} s and watched every agent after {t_all - t0:.3f} s")
            f.start("d-2")
            wait(lambda: f.members("d-1") == 2, "d-2 back")
            wait(lambda: metric_sum(f.metrics("d-1"), "envdrift_active_agents") < a.agents,
                 "d-1 releases d-2's agents")
            time.sleep(5)
        lg.send_signal(signal.SIGTERM)
        lg.wait(timeout=60)
        result["kills"] = kills
        worst = max(k["takeover_s"] for k in kills)
        print(f"failover (SIGKILL to every agent watched again): worst {worst:.3f} s of {len(kills)}")
        result["worst_takeover_s"] = worst
        result["load_average_at_end"] = os.getloadavg()
    finally:
        f.stop()
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
