"""End to end: the real ``envdrift serve`` binary, fed by this client, raises a drift alarm.

The daemon runs on free loopback ports (Zenoh ``tcp/127.0.0.1``, multicast scouting off, HTTP
``127.0.0.1``) with an average-reward monitor whose reference (mu, sigma) is inline in the
config; an agent wrapped in :class:`EnvdriftMonitor` publishes a stream whose rewards drop
half-way. The alarm must arrive over Zenoh and be served by ``GET /alarms``, and the metric
names that ``deploy/`` relies on must be in ``GET /metrics``.

The binary comes from ``ENVDRIFT_BIN`` (default ``target/debug/envdrift`` at the repository
root, which ``bash tests/run.sh`` builds). Without it the test skips, except under CI
(``CI=true``), where that is a failure.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import re
import signal
import subprocess
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Any, Iterator, List, NamedTuple, Optional, Sequence

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

import zenoh

from envdrift_client import (
    Alarm,
    EnvdriftMonitor,
    Incident,
    Publisher,
    alarm_stream,
    incident_stream,
)

from conftest import free_port

ROOT = Path(__file__).resolve().parents[3]
AGENT = "e2e-walker"
LUCKY = "e2e-lucky"
TOKEN = "e2e-secret"
DRIFT_AT = 600
STEPS = 1200


def daemon_binary() -> Path:
    path = Path(os.environ.get("ENVDRIFT_BIN") or ROOT / "target" / "debug" / "envdrift")
    if not os.access(path, os.X_OK):
        msg = f"daemon binary {path} not found (set ENVDRIFT_BIN or run `cargo build`)"
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    usage = subprocess.run(
        [str(path), "serve", "--help"], capture_output=True, text=True, timeout=30
    )
    if "--config" not in usage.stdout:
        # The crate skeleton's placeholder `serve` (no options, "not built yet").
        pytest.skip(f"{path} has no `serve --config` yet: the daemon is not in this build")
    return path


class Daemon(NamedTuple):
    proc: subprocess.Popen
    zenoh: str
    http: str
    log: Path


def http_get(url: str, timeout: float = 5.0) -> Any:
    with urllib.request.urlopen(url, timeout=timeout) as r:  # loopback only
        body = r.read()
        return json.loads(body) if r.headers.get_content_type() == "application/json" else body.decode()


def daemon_pid(proc: subprocess.Popen, wrapped: bool) -> int:
    if not wrapped:
        return proc.pid
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
    assert len(children) == 1, f"expected one child of the wrapper, got {children}"
    return int(children[0])


def wait_ready(d: Daemon, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if d.proc.poll() is not None:
            pytest.fail(f"daemon exited with {d.proc.returncode}:\n{d.log.read_text()[-4000:]}")
        try:
            with urllib.request.urlopen(f"{d.http}/readyz", timeout=2) as r:
                if r.status == 200:
                    return
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            pass
        time.sleep(0.1)
    pytest.fail(f"daemon not ready after {timeout} s:\n{d.log.read_text()[-4000:]}")


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[Daemon]:
    with started_daemon(tmp_path) as d:
        yield d


@contextlib.contextmanager
def started_daemon(
    tmp_path: Path, wrapper: Sequence[str] = (), extra_env: Optional[dict] = None
) -> Iterator[Daemon]:
    """The daemon on free loopback ports, ready; SIGTERM by PID (exit 0 required) at the end.

    ``wrapper`` runs it under another program (strace), which must exec it as its child.
    """
    binary = daemon_binary()
    zport, hport = free_port(), free_port()
    config = tmp_path / "envdrift.toml"
    config.write_text(
        f"""
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:{zport}"]
connect = []

[bus]
prefix = "envdrift"

[http]
listen = "127.0.0.1:{hport}"
token = "{TOKEN}"

[alarms]
log = "{tmp_path / 'alarms.jsonl'}"

[limits]
max_agents = 8

[[monitor]]
name = "avg-reward-20"
agents = ["{AGENT}", "e2e-step-*"]
avg_reward = {{ window = 20, mu = 0.0, sigma = 1.0 }}
detector = {{ kind = "page-hinkley", threshold = 50.0 }}

# Two-sided, on an agent whose rewards RISE: ADWIN fires and the sign filter suppresses it.
[[monitor]]
name = "avg-reward-adwin"
agents = ["{LUCKY}"]
avg_reward = {{ window = 20, mu = 0.0, sigma = 1.0 }}
detector = {{ kind = "adwin" }}
"""
    )
    log = tmp_path / "daemon.log"
    env = {k: v for k, v in os.environ.items() if not k.startswith("ENVDRIFT_")}
    env.setdefault("RUST_LOG", "info")
    env.update(extra_env or {})
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [*wrapper, str(binary), "serve", "--config", str(config)],
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
        )
    d = Daemon(proc, f"tcp/127.0.0.1:{zport}", f"http://127.0.0.1:{hport}", log)
    try:
        wait_ready(d)
        yield d
    finally:
        if proc.poll() is None:
            # Our child, by its PID; under a wrapper, the wrapper's own child (the daemon).
            os.kill(daemon_pid(proc, bool(wrapper)), signal.SIGTERM)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
                pytest.fail(f"daemon ignored SIGTERM:\n{log.read_text()[-4000:]}")
            if proc.returncode != 0:  # SIGTERM is a graceful stop: exit 0
                pytest.fail(f"daemon exited {proc.returncode} on SIGTERM:\n{log.read_text()[-4000:]}")


class DriftingWalk(gymnasium.Env):  # type: ignore[type-arg]
    """A 2-D random walk whose step reward is N(0, 0.3) until ``drift_at``, then N(shift, 0.3)."""

    def __init__(self, drift_at: int, shift: float = -3.0, seed: int = 7) -> None:
        self.shift = shift
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.drift_at, self.total, self.rng = drift_at, 0, random.Random(seed)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None) -> Any:
        super().reset(seed=seed)
        self.n, self.pos = 0, np.zeros(2)
        return self.pos.copy(), {}

    def step(self, action: Any) -> Any:
        self.n += 1
        self.total += 1
        self.pos = self.pos + np.array([float(action[0]), self.rng.gauss(0.0, 0.1)])
        mean = 0.0 if self.total <= self.drift_at else self.shift
        return self.pos.copy(), self.rng.gauss(mean, 0.3), False, self.n >= 200, {}


def run_agent(
    daemon: Daemon, agent: str, shift: float, messages: str = "state-action", batch: int = 1
) -> None:
    """One wrapped environment, STEPS steps, the rewards shifting by ``shift`` at DRIFT_AT."""
    env = EnvdriftMonitor(DriftingWalk(DRIFT_AT, shift), agent=agent, connect=[daemon.zenoh],
                          on_error="raise", messages=messages, batch=batch)
    try:
        topics = ("state", "action") if messages == "state-action" else ("step",)
        assert env.publisher.wait_for_subscriber(topics, timeout=30), "daemon never subscribed"
        env.reset(seed=0)
        for i in range(STEPS):
            _, _, terminated, truncated, _ = env.step(
                np.array([0.1 * ((i % 7) - 3)], dtype=np.float32)
            )
            if terminated or truncated:
                env.reset()
    finally:
        env.close()


def test_drifting_agent_raises_an_alarm_over_zenoh_and_http(daemon: Daemon) -> None:
    with alarm_stream(agent=AGENT, connect=[daemon.zenoh]) as alarms:
        run_agent(daemon, AGENT, -3.0)
        alarm = alarms.get(timeout=30)
        assert alarm is not None, f"no alarm over Zenoh:\n{daemon.log.read_text()[-4000:]}"

    assert isinstance(alarm, Alarm)
    assert (alarm.agent, alarm.monitor, alarm.detector) == (AGENT, "avg-reward-20", "page-hinkley")
    assert alarm.score < 0  # average reward dropped
    # Raised after the drift, not before: t of the transition's first state, and t counts
    # every state, the episode_start ones included (one per 200 steps).
    assert alarm.t is not None and alarm.t >= DRIFT_AT
    assert alarm.step >= DRIFT_AT - 1

    served = http_get(f"{daemon.http}/alarms?agent={AGENT}")
    served_list: List[dict] = served["alarms"] if isinstance(served, dict) else served
    assert any(Alarm.from_dict(a) == alarm for a in served_list), served

    metrics = http_get(f"{daemon.http}/metrics")
    m = re.search(
        rf'^envdrift_alarms_total\{{[^}}]*agent="{AGENT}"[^}}]*\}} (\S+)', metrics, re.M
    )
    assert m and float(m.group(1)) >= 1, metrics
    steps = re.search(rf'^envdrift_steps_total\{{[^}}]*agent="{AGENT}"[^}}]*\}} (\S+)', metrics, re.M)
    assert steps and float(steps.group(1)) > DRIFT_AT, metrics


def test_a_drift_is_one_incident_that_counts_its_alarms(daemon: Daemon) -> None:
    with incident_stream(agent=AGENT, connect=[daemon.zenoh]) as incidents:
        run_agent(daemon, AGENT, -3.0)
        firing = incidents.get(timeout=30)
        assert firing is not None, f"no incident over Zenoh:\n{daemon.log.read_text()[-4000:]}"
    assert isinstance(firing, Incident) and firing.is_firing and firing.count == 1
    assert (firing.agent, firing.monitor, firing.detector) == (AGENT, "avg-reward-20", "page-hinkley")
    assert firing.first_score < 0 and firing.first_step >= DRIFT_AT - 1

    def settled() -> Optional[tuple]:
        metrics = http_get(f"{daemon.http}/metrics")
        steps = re.search(rf'^envdrift_steps_total\{{[^}}]*agent="{AGENT}"[^}}]*\}} (\S+)',
                          metrics, re.M)
        if not steps or float(steps.group(1)) < STEPS:
            return None
        alarms = http_get(f"{daemon.http}/alarms?agent={AGENT}")["alarms"]
        served = http_get(f"{daemon.http}/incidents?agent={AGENT}")["incidents"]
        return (alarms, served) if served and served[0]["count"] == len(alarms) else None

    alarms, served = wait_for(settled, "every step scored and its alarms counted")
    assert len(served) == 1, served
    incident = Incident.from_dict(served[0])
    assert incident.id == firing.id and incident.is_firing and incident.first_step == firing.first_step
    assert all(Alarm.from_dict(a).incident == firing.id for a in alarms)
    metrics = http_get(f"{daemon.http}/metrics")
    assert re.search(r'^envdrift_open_incidents\{monitor="avg-reward-20"\} 1$', metrics, re.M), metrics
    # The operator resolves it: refused without the token, then resolved once.
    url = f"{daemon.http}/incidents/{incident.id}/resolve"
    with pytest.raises(urllib.error.HTTPError) as refused:
        urllib.request.urlopen(urllib.request.Request(url, method="POST"), timeout=30)
    assert refused.value.code == 401
    req = urllib.request.Request(url, method="POST", headers={"Authorization": f"Bearer {TOKEN}"})
    with urllib.request.urlopen(req, timeout=30) as r:
        done = Incident.from_dict(json.loads(r.read()))
    assert done.is_resolved and done.how == "api" and done.count == len(alarms)


@pytest.mark.parametrize("messages, batch", [("step", 1), ("step", 64)])
def test_step_messages_and_binary_batches_raise_the_alarm(
    daemon: Daemon, messages: str, batch: int
) -> None:
    agent = f"e2e-step-{batch}"
    with alarm_stream(agent=agent, connect=[daemon.zenoh]) as alarms:
        run_agent(daemon, agent, -3.0, messages=messages, batch=batch)
        alarm = alarms.get(timeout=30)
        assert alarm is not None, f"no alarm over Zenoh:\n{daemon.log.read_text()[-4000:]}"
    assert alarm.agent == agent and alarm.monitor == "avg-reward-20"
    assert alarm.t is not None and alarm.t >= DRIFT_AT and alarm.score < 0


def wait_for(pred: Any, what: str, timeout: float = 30.0) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.1)
    pytest.fail(f"timed out waiting for {what}")


def test_deploy_files_use_metrics_the_daemon_exports(daemon: Daemon) -> None:
    """Every metric in deploy/ (dashboard, alert rules) is a family in the live /metrics.

    prometheus-client prints a labelled family only once it has a series, so first make every
    kind of event happen: a drift alarm, a suppressed detection, a rejected message, a reload.
    """
    run_agent(daemon, AGENT, -3.0)
    run_agent(daemon, LUCKY, +3.0)
    # A name the monitors watch: the daemon subscribes only to their agents' keys.
    with Publisher(AGENT, connect=[daemon.zenoh]) as bad:
        assert bad.wait_for_subscriber(("state",), timeout=30)
        bad.session.put("envdrift/e2e-walker/state", b"{not json", encoding=zenoh.Encoding.APPLICATION_JSON)
    req = urllib.request.Request(f"{daemon.http}/reload", method="POST",
                                 headers={"Authorization": f"Bearer {TOKEN}"})
    with urllib.request.urlopen(req, timeout=30) as r:
        assert r.status == 200
    wanted = ("envdrift_alarms_total", "envdrift_suppressed_detections_total",
              "envdrift_rejected_messages_total", "envdrift_reloads_total")

    def metrics_with_every_family() -> Optional[str]:
        t = http_get(f"{daemon.http}/metrics")
        return t if all(f in t for f in wanted) else None

    text = wait_for(metrics_with_every_family, f"{', '.join(wanted)} in /metrics")
    assert re.search(r'^envdrift_rejected_messages_total\{reason="malformed_json"\} [1-9]', text, re.M), text
    families = dict(re.findall(r"^# TYPE (\S+) (\S+)$", text, re.M))
    suffix_type = {"_total": "counter", "_bucket": "histogram", "_sum": "histogram",
                   "_count": "histogram"}
    used = set()
    for f in [ROOT / "deploy" / "grafana" / "envdrift-dashboard.json",
              ROOT / "deploy" / "prometheus" / "alerts.yml"]:
        used |= set(re.findall(r"\b(envdrift_[a-z_]+)\b", f.read_text()))
    assert used
    for name in sorted(used):
        family, kind = name, None
        for suffix, t in suffix_type.items():
            if name.endswith(suffix) and name[: -len(suffix)] in families:
                family, kind = name[: -len(suffix)], t
        assert family in families, f"{name} is used in deploy/ but the daemon exports no {family}"
        if kind:
            assert families[family] == kind, f"{family} is a {families[family]}, not a {kind}"
        else:
            assert families[family] in ("gauge", "unknown", "info", "stateset"), (
                f"{name} is a {families[family]}: query it with its suffix"
            )


def prometheus_binary() -> str:
    import shutil

    path = os.environ.get("PROMETHEUS") or shutil.which("prometheus")
    if not path:
        msg = "prometheus is not installed (.ci/run takes it from Debian's prometheus package)"
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return path


def prom_query(base: str, expr: str) -> List[dict]:
    url = f"{base}/api/v1/query?" + urllib.parse.urlencode({"query": expr})
    body = http_get(url)
    assert body["status"] == "success", (expr, body)
    return list(body["data"]["result"])


def test_prometheus_scrapes_the_daemon_and_fires_the_drift_alert(
    daemon: Daemon, tmp_path: Path
) -> None:
    """deploy/prometheus against the live daemon: scraped, the drift alert fires, and every
    dashboard query runs; the core panels' queries return data."""
    prometheus = prometheus_binary()
    deploy = ROOT / "deploy"
    conf = (deploy / "prometheus" / "prometheus.yml").read_text()
    conf = conf.replace("127.0.0.1:9464", daemon.http.removeprefix("http://"))
    conf = re.sub(r"(scrape_interval|evaluation_interval): \d+s", r"\1: 1s", conf)
    conf = conf.replace("scrape_timeout: 4s", "scrape_timeout: 1s")
    (tmp_path / "prometheus.yml").write_text(conf)
    (tmp_path / "alerts.yml").write_text((deploy / "prometheus" / "alerts.yml").read_text())
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    log = tmp_path / "prometheus.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [prometheus, f"--config.file={tmp_path / 'prometheus.yml'}",
             f"--storage.tsdb.path={tmp_path / 'tsdb'}", f"--web.listen-address=127.0.0.1:{port}"],
            stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        )
    try:
        def scraped() -> bool:
            if proc.poll() is not None:
                pytest.fail(f"prometheus exited {proc.returncode}:\n{log.read_text()[-3000:]}")
            try:
                return bool(prom_query(base, 'up{job="envdrift"} == 1'))
            except (urllib.error.URLError, ConnectionError):
                return False

        wait_for(scraped, "prometheus to scrape the daemon", timeout=60)
        run_agent(daemon, AGENT, -3.0)

        def drift_alert_firing() -> Optional[dict]:
            alerts = http_get(f"{base}/api/v1/alerts")["data"]["alerts"]
            return next((a for a in alerts if a["labels"]["alertname"] == "EnvdriftDriftIncident"
                         and a["state"] == "firing"), None)

        alert = wait_for(drift_alert_firing, "EnvdriftDriftIncident to fire", timeout=60)
        assert alert["labels"]["monitor"] == "avg-reward-20"
        time.sleep(3)  # a few more scrapes, so that rate() has two samples in its window

        dash = json.loads((deploy / "grafana" / "envdrift-dashboard.json").read_text())
        results = {}
        for p in dash["panels"]:
            for t in p.get("targets", []):
                expr = t["expr"].replace("$__rate_interval", "10s")
                expr = re.sub(r"\$\w+", ".*", expr)
                results.setdefault(p["title"], []).append(prom_query(base, expr))
        must_have_data = ["Ready", "Active agents", "Steps / s", "Alarms (24 h)",
                          "Open incidents", "Incidents (24 h)", "Open incidents per monitor",
                          "Normalised score per agent and monitor",
                          "Alarms per agent, monitor and detector", "Steps / s per agent",
                          "Step processing time", "Models"]
        for title in must_have_data:
            assert any(results[title]), f"dashboard panel {title!r} shows nothing: {results[title]}"
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)  # our child, by its PID
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)


def unit_syscall_filter() -> "set[str]":
    """The syscalls deploy/envdrift.service allows: @system-service minus ~@privileged
    @resources, expanded recursively by systemd-analyze."""
    import shutil

    exe = shutil.which("systemd-analyze")
    if not exe:
        if os.environ.get("CI") == "true":
            pytest.fail("systemd-analyze is missing")
        pytest.skip("systemd-analyze is not installed")
    unit = (ROOT / "deploy" / "envdrift.service").read_text()
    assert "SystemCallFilter=@system-service\n" in unit
    assert "SystemCallFilter=~@privileged @resources\n" in unit

    def expand(group: str, seen: "set[str]") -> "set[str]":
        out = subprocess.run([exe, "syscall-filter", group], capture_output=True, text=True,
                             check=True, timeout=60).stdout
        names: "set[str]" = set()
        for line in out.splitlines()[1:]:
            item = line.strip()
            if not item or item.startswith("#"):
                continue
            if item.startswith("@"):
                if item not in seen:
                    seen.add(item)
                    names |= expand(item, seen)
            else:
                names.add(item)
        return names

    return expand("@system-service", set()) - expand("@privileged", set()) - expand(
        "@resources", set()
    )


NO_IFADDRS = """
#include <errno.h>
#include <ifaddrs.h>
int getifaddrs(struct ifaddrs **ifap) { (void)ifap; errno = EAFNOSUPPORT; return -1; }
"""


def test_daemon_stays_inside_the_units_sandbox(tmp_path: Path) -> None:
    """Under strace: start, ingest (JSON and a binary batch), alarm, HTTP, SIGHUP reload,
    SIGTERM. Every syscall the daemon makes must pass the unit's SystemCallFilter, it must
    open only AF_INET/AF_INET6/AF_UNIX sockets (RestrictAddressFamilies) and never map memory
    writable and executable at once (MemoryDenyWriteExecute).

    Zenoh lists network interfaces with getifaddrs(), which opens an AF_NETLINK socket; under
    the unit that fails with EAFNOSUPPORT. The daemon runs here with a getifaddrs() that fails
    that way (LD_PRELOAD), and must still do all of the above."""
    import shutil

    strace, cc = shutil.which("strace"), shutil.which("cc")
    if not strace or not cc:
        if os.environ.get("CI") == "true":
            pytest.fail("strace or cc is missing (.ci/run installs strace; cc comes with Rust)")
        pytest.skip("strace or cc is not installed")
    allowed = unit_syscall_filter()
    shim_c, shim = tmp_path / "noifaddrs.c", tmp_path / "noifaddrs.so"
    shim_c.write_text(NO_IFADDRS)
    subprocess.run([cc, "-shared", "-fPIC", "-o", str(shim), str(shim_c)], check=True, timeout=120)
    trace = tmp_path / "strace.out"
    with started_daemon(tmp_path, [strace, "-f", "-qq", "-o", str(trace)],
                        {"LD_PRELOAD": str(shim)}) as d:
        with alarm_stream(agent=AGENT, connect=[d.zenoh]) as alarms:
            run_agent(d, AGENT, -3.0)
            assert alarms.get(timeout=30) is not None
        run_agent(d, "e2e-step-64", -3.0, messages="step", batch=64)
        for path in ("/metrics", "/agents", f"/alarms?agent={AGENT}"):
            http_get(d.http + path)
        os.kill(daemon_pid(d.proc, True), signal.SIGHUP)
        time.sleep(1)
    text = trace.read_text()
    used = set(re.findall(r"^\d+ +([a-z_0-9]+)\(", text, re.M))
    used |= set(re.findall(r"<\.\.\. ([a-z_0-9]+) resumed", text))
    assert len(used) > 20, text[:2000]
    assert not used - allowed, f"syscalls outside SystemCallFilter: {sorted(used - allowed)}"
    families = set(re.findall(r"^\d+ +socket\((AF_[A-Z0-9]+)", text, re.M))
    assert families and families <= {"AF_INET", "AF_INET6", "AF_UNIX"}, families
    wx = [l for l in text.splitlines()
          if re.search(r"(mmap|mprotect)\(.*PROT_WRITE\|PROT_EXEC|PROT_EXEC\|PROT_WRITE", l)
          or re.search(r"(mmap|mprotect)\(.*PROT_READ\|PROT_WRITE\|PROT_EXEC", l)]
    assert not wx, wx[:5]
