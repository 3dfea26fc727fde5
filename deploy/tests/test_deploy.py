"""Offline checks of deploy/: the systemd unit, the Prometheus config and rules, the dashboard.

Tools: ``systemd-analyze`` (Debian ``systemd``) and ``promtool`` (Debian ``prometheus``; path
from ``PROMTOOL`` or ``PATH``). Without them these tests skip, except under CI (``CI=true``),
where a missing tool is a failure: .ci/run installs both.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Dict, Iterator, List, Set

import pytest

DEPLOY = Path(__file__).resolve().parents[1]
ROOT = DEPLOY.parent
UNIT = DEPLOY / "envdrift.service"
PROM = DEPLOY / "prometheus"
DASHBOARD = DEPLOY / "grafana" / "envdrift-dashboard.json"

# The daemon's metric families (docs/operations.md), as Prometheus sees them after scraping:
# counters carry _total, histograms _bucket/_sum/_count.
DAEMON_METRICS = {
    "envdrift_steps_total",
    "envdrift_alarms_total",
    "envdrift_suppressed_detections_total",
    "envdrift_held_detections_total",
    "envdrift_score",
    "envdrift_rejected_messages_total",
    "envdrift_dropped_messages_total",
    "envdrift_step_duration_seconds_bucket",
    "envdrift_step_duration_seconds_sum",
    "envdrift_step_duration_seconds_count",
    "envdrift_active_agents",
    "envdrift_model_info",
    "envdrift_up",
    "envdrift_reloads_total",
    "envdrift_alarm_log_errors_total",
    "envdrift_alarm_log_pending",
    "envdrift_alarm_log_lost_total",
    "envdrift_open_incidents",
    "envdrift_incidents_opened_total",
    "envdrift_incidents_resolved_total",
}


def tool(name: str, env: str = "") -> str:
    path = os.environ.get(env) if env else None
    path = path or shutil.which(name)
    if not path:
        msg = f"{name} is not installed (.ci/run installs it)"
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return path


def run(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    # Without ENVDRIFT_* (ENVDRIFT_BIN is set for these tests): the daemon reads those as
    # configuration overrides and refuses unknown ones.
    env = {k: v for k, v in os.environ.items() if not k.startswith("ENVDRIFT_")}
    return subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=120, env=env)


def unit_copy(tmp_path: Path) -> Path:
    """The unit with ExecStart pointing at an executable that exists here, for verify."""
    binary = os.environ.get("ENVDRIFT_BIN") or str(ROOT / "target" / "debug" / "envdrift")
    if not os.access(binary, os.X_OK):
        binary = "/bin/true"
    text = UNIT.read_text().replace("/usr/local/bin/envdrift", binary)
    out = tmp_path / "envdrift.service"
    out.write_text(text)
    return out


def unit_settings() -> Dict[str, List[str]]:
    settings: Dict[str, List[str]] = {}
    for line in UNIT.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith(("#", ";", "[")):
            key, _, value = line.partition("=")
            settings.setdefault(key, []).append(value)
    return settings


# --- systemd ---------------------------------------------------------------------------


def test_unit_is_hardened_as_promised() -> None:
    s = unit_settings()
    expected = {
        "Type": "notify",
        "DynamicUser": "yes",
        "ProtectSystem": "strict",
        "ProtectHome": "yes",
        "PrivateTmp": "yes",
        "NoNewPrivileges": "yes",
        "StateDirectory": "envdrift",
        "CapabilityBoundingSet": "",
        "MemoryDenyWriteExecute": "yes",
        "RestrictAddressFamilies": "AF_INET AF_INET6 AF_UNIX",
        "ExecReload": "/bin/kill -HUP $MAINPID",
    }
    for key, value in expected.items():
        assert value in s.get(key, []), f"{key}={value} missing from {UNIT.name}"
    assert "@system-service" in s["SystemCallFilter"]
    assert s["WatchdogSec"] and s["ExecStart"] == [
        "/usr/local/bin/envdrift serve --config /etc/envdrift/envdrift.toml"
    ]


def test_unit_state_directory_holds_the_example_alarm_log() -> None:
    config = (ROOT / "config" / "envdrift.toml").read_text()
    m = re.search(r'^log\s*=\s*"([^"]+)"', config, re.M)
    assert m, "config/envdrift.toml has no [alarms] log"
    assert m.group(1).startswith("/var/lib/envdrift/")


def test_systemd_analyze_verify(tmp_path: Path) -> None:
    exe = tool("systemd-analyze")
    unit = unit_copy(tmp_path)
    r = run(exe, "verify", str(unit))
    # verify exits 0 on unknown keys, only warning about them: any line about our unit fails.
    ours = [l for l in (r.stdout + r.stderr).splitlines() if "envdrift" in l]
    assert r.returncode == 0 and not ours, r.stdout + r.stderr


def test_systemd_security_exposure_is_low(tmp_path: Path) -> None:
    exe = tool("systemd-analyze")
    unit = unit_copy(tmp_path)
    # --threshold is on systemd's 0..100 scale: 20 is an exposure of 2.0 ("OK"; 10 = "SAFE").
    r = run(exe, "security", "--offline=yes", "--threshold=20", str(unit))
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr


# --- Prometheus ------------------------------------------------------------------------


def test_promtool_checks_config_and_rules() -> None:
    promtool = tool("promtool", "PROMTOOL")
    r = run(promtool, "check", "config", "prometheus.yml", cwd=PROM)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "SUCCESS" in r.stdout + r.stderr


def test_alert_rules_unit_tests() -> None:
    promtool = tool("promtool", "PROMTOOL")
    r = run(promtool, "test", "rules", "alerts_test.yml", cwd=PROM)
    assert r.returncode == 0, r.stdout + r.stderr


def test_scrape_target_is_the_daemons_http_listen() -> None:
    config = (ROOT / "config" / "envdrift.toml").read_text()
    m = re.search(r'^\[http\][^\[]*?^listen\s*=\s*"([^"]+)"', config, re.M | re.S)
    assert m, "config/envdrift.toml has no [http] listen"
    assert f'"{m.group(1)}"' in (PROM / "prometheus.yml").read_text()


# --- Grafana ---------------------------------------------------------------------------


def dashboard() -> dict:
    return json.loads(DASHBOARD.read_text())


def panels(d: dict) -> Iterator[dict]:
    for p in d["panels"]:
        yield p
        yield from p.get("panels", [])


def exprs(d: dict) -> List[str]:
    out = [t["expr"] for p in panels(d) for t in p.get("targets", [])]
    out += [a["expr"] for a in d["annotations"]["list"] if "expr" in a]
    return out


def metric_names(expr: str) -> Set[str]:
    return set(re.findall(r"\b(envdrift_[a-z_]+)\b", expr))


def test_dashboard_is_a_grafana_dashboard() -> None:
    d = dashboard()
    assert d["uid"] and d["title"] == "envdrift" and d["schemaVersion"] >= 36
    ids = [p["id"] for p in panels(d)]
    assert len(ids) == len(set(ids)), "panel ids must be unique"
    for p in panels(d):
        g = p["gridPos"]
        assert 0 <= g["x"] and g["x"] + g["w"] <= 24 and g["h"] > 0, p["title"]
        if p["type"] != "row":
            assert p["targets"], f"panel {p['title']!r} has no query"
            refs = [t["refId"] for t in p["targets"]]
            assert len(refs) == len(set(refs)), p["title"]
    variables = {v["name"] for v in d["templating"]["list"]}
    assert {"datasource", "instance", "agent", "monitor"} <= variables
    used = set(re.findall(r"\$(\w+)", json.dumps(d)))
    assert used - {"__rate_interval"} <= variables, used - variables


def test_dashboard_covers_the_promised_panels() -> None:
    titles = " | ".join(p["title"].lower() for p in panels(dashboard()))
    for needed in ["steps / s per agent", "normalised score", "alarms", "open incidents",
                   "incidents opened and resolved", "rejected", "step processing time",
                   "active agents", "models"]:
        assert needed in titles, f"no panel about {needed!r}: {titles}"


def test_dashboard_and_rules_use_only_daemon_metrics() -> None:
    used: Set[str] = set()
    for e in exprs(dashboard()):
        used |= metric_names(e)
    used |= metric_names((PROM / "alerts.yml").read_text())
    assert used and used <= DAEMON_METRICS, used - DAEMON_METRICS


def test_dashboard_queries_are_valid_promql(tmp_path: Path) -> None:
    promtool = tool("promtool", "PROMTOOL")
    rules = {"groups": [{"name": "dashboard", "rules": []}]}
    for i, e in enumerate(exprs(dashboard())):
        e = e.replace("$__rate_interval", "1m")
        e = re.sub(r"\$\w+", ".*", e)
        rules["groups"][0]["rules"].append({"record": f"dashboard:query_{i}", "expr": e})
    f = tmp_path / "dashboard_rules.yml"
    f.write_text(json.dumps(rules))  # JSON is YAML
    r = run(promtool, "check", "rules", str(f))
    assert r.returncode == 0, r.stdout + r.stderr


# --- The fleet topology (deploy/fleet) -------------------------------------------------

FLEET = DEPLOY / "fleet"


def envdrift_bin() -> str:
    binary = os.environ.get("ENVDRIFT_BIN") or str(ROOT / "target" / "debug" / "envdrift")
    if not os.access(binary, os.X_OK):
        pytest.skip(f"no envdrift binary at {binary} (tests/run.sh builds it)")
    return binary


def fleet_members() -> List[Dict[str, str]]:
    import tomllib

    out = []
    for f in sorted(FLEET.glob("member-*.toml")):
        c = tomllib.loads(f.read_text())
        out.append({"file": f.name, "mode": c["zenoh"]["mode"], "connect": c["zenoh"]["connect"],
                    "http": c["http"]["listen"], "log": c["alarms"]["log"],
                    "fleet": c["fleet"]["name"], "member": c["fleet"]["member"]})
    return out


def test_fleet_members_are_clients_of_the_router_in_one_fleet() -> None:
    members = fleet_members()
    assert len(members) >= 2
    router = (FLEET / "envdrift-router.service").read_text()
    listen = re.search(r"^ExecStart=/usr/local/bin/envdrift router --listen (\S+)$", router, re.M)
    assert listen, "the router unit runs `envdrift router --listen ...`"
    for m in members:
        assert m["mode"] == "client" and m["connect"] == [listen.group(1)], m
    assert len({m["fleet"] for m in members}) == 1
    for key in ("member", "http", "log"):
        assert len({m[key] for m in members}) == len(members), f"members share a {key}"
    # Each member's alarm log is in its instance's StateDirectory (envdrift/%i).
    for m in members:
        assert m["log"].startswith(f"/var/lib/envdrift/{m['member']}/"), m
    assert "StateDirectory=envdrift/%i" in (FLEET / "envdrift@.service").read_text()


def test_fleet_member_configs_pass_the_daemons_check() -> None:
    binary = envdrift_bin()
    for f in sorted(FLEET.glob("member-*.toml")):
        # Not this machine's ports and paths: the members' state directories are systemd's.
        r = run(binary, "serve", "--check", "--no-host-checks", "--config", str(f))
        assert r.returncode == 0, r.stdout + r.stderr


def test_fleet_prometheus_scrapes_every_member() -> None:
    text = (FLEET / "prometheus.yml").read_text()
    for m in fleet_members():
        assert f'"{m["http"]}"' in text, m
    promtool = tool("promtool", "PROMTOOL")
    r = run(promtool, "check", "config", "prometheus.yml", cwd=FLEET)
    assert r.returncode == 0, r.stdout + r.stderr


def test_fleet_units_verify(tmp_path: Path) -> None:
    exe = tool("systemd-analyze")
    binary = os.environ.get("ENVDRIFT_BIN") or str(ROOT / "target" / "debug" / "envdrift")
    if not os.access(binary, os.X_OK):
        binary = "/bin/true"
    units = []
    for src, name in [("envdrift-router.service", "envdrift-router.service"),
                      ("envdrift@.service", "envdrift@member-1.service")]:
        out = tmp_path / name
        out.write_text((FLEET / src).read_text().replace("/usr/local/bin/envdrift", binary))
        units.append(str(out))
    r = run(exe, "verify", *units)
    ours = [l for l in (r.stdout + r.stderr).splitlines() if "envdrift" in l]
    assert r.returncode == 0 and not ours, r.stdout + r.stderr


def test_the_router_runs_on_loopback_and_stops_on_sigterm() -> None:
    import signal
    import socket
    import time

    binary = envdrift_bin()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    p = subprocess.Popen([binary, "router", "--listen", f"tcp/127.0.0.1:{port}"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert p.poll() is None, p.stderr.read() if p.stderr else ""
                assert time.monotonic() < deadline, "the router never listened"
                time.sleep(0.05)
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=30) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    bad = run(binary, "router", "--listen", "tcp/0.0.0.0:7447")
    assert bad.returncode != 0 and "wildcard" in (bad.stdout + bad.stderr).lower(), bad.stderr
