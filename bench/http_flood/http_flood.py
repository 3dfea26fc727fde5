#!/usr/bin/env python3
"""Floods a running `envdrift serve` with half-sent HTTP requests and reports what it did.

Opens --connections TCP connections to --addr (loopback only), each sending half a request
head and then nothing, holds them, and meanwhile asks GET /livez on a fresh connection every
--probe-every seconds. Prints, as one JSON object: how many connections were opened, how many
the server closed within --refused-within seconds of opening (refused at the cap), how many
it closed later (timed out), how many it never closed within --hold seconds, whether /livez
answered while the flood was held, the seconds from the flood's end until /livez answered 200
again, and the daemon's envdrift_http_* samples afterwards. With --pid, also the daemon's
resident memory before the flood and once it is held; --head-bytes pads each half-sent head.

    ulimit -n 512; envdrift serve --config CONFIG &      # the daemon with few descriptors
    python3 bench/http_flood/http_flood.py --addr 127.0.0.1:9464 --connections 3000

Standard library only. This process needs more descriptors than --connections.
"""

import argparse
import json
import selectors
import socket
import time

HALF = b"GET /livez HTTP/1.1\r\nHost: envdrift\r\nUser-Agent: sl"


def rss_kib(pid):
    """Resident memory of process `pid` in KiB (Linux), or None without a pid."""
    if pid is None:
        return None
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return None


def get(addr, path, timeout):
    """(status, body) of GET path on a new connection, or None if it got no answer."""
    try:
        with socket.create_connection(addr, timeout=timeout) as s:
            s.sendall(f"GET {path} HTTP/1.1\r\nHost: envdrift\r\nConnection: close\r\n\r\n".encode())
            raw = b""
            while True:
                chunk = s.recv(65536)
                if not chunk:
                    break
                raw += chunk
    except OSError:
        return None
    head, _, body = raw.partition(b"\r\n\r\n")
    parts = head.split(b" ")
    if len(parts) < 2 or not parts[1].isdigit():
        return None
    return int(parts[1]), body.decode(errors="replace")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--addr", default="127.0.0.1:9464")
    ap.add_argument("--connections", type=int, default=3000)
    ap.add_argument("--hold", type=float, default=60.0, help="seconds to wait for the server to close them")
    ap.add_argument("--refused-within", type=float, default=1.0)
    ap.add_argument("--probe-every", type=float, default=0.2)
    ap.add_argument("--head-bytes", type=int, default=0, help="pad each half-sent head with a header this long")
    ap.add_argument("--settle", type=float, default=3.0, help="seconds to let the server read the flood before --pid's sample")
    ap.add_argument("--pid", type=int, help="the daemon's pid: report its resident memory before and once flooded")
    a = ap.parse_args()
    host, port = a.addr.rsplit(":", 1)
    if host not in ("127.0.0.1", "localhost", "::1"):
        raise SystemExit("loopback addresses only")
    addr = (host, int(port))

    half = HALF
    if a.head_bytes:
        half = b"GET /livez HTTP/1.1\r\nHost: envdrift\r\nX-Pad: " + b"a" * a.head_bytes
    rss_before = rss_kib(a.pid)

    sel = selectors.DefaultSelector()
    opened_at = {}
    closed = {"refused": 0, "timed_out": 0}

    def drain(timeout):
        """Notes every connection the server closed, by how long after its opening."""
        for key, _ in sel.select(timeout=timeout):
            s = key.fileobj
            try:
                data = s.recv(4096)
            except (ConnectionResetError, BlockingIOError):
                data = b""
            if data:
                continue  # an answer (none expected); wait for the close
            late = time.monotonic() - opened_at[s] > a.refused_within
            closed["timed_out" if late else "refused"] += 1
            sel.unregister(s)
            s.close()
            del opened_at[s]

    connect_failed = 0
    opened = 0
    for _ in range(a.connections):
        try:
            s = socket.create_connection(addr, timeout=1)
        except OSError:
            # A server that accepts no more leaves its backlog full and each further connect
            # waits out its timeout: stop after 20 of them.
            connect_failed += 1
            if connect_failed >= 20:
                break
            continue
        opened += 1
        try:
            s.sendall(half)
        except OSError:
            closed["refused"] += 1  # closed by the server while we were still sending
            s.close()
            continue
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ)
        opened_at[s] = time.monotonic()
        drain(0)
    flood_end = time.monotonic()
    rss_flooded = None
    if a.pid is not None:
        time.sleep(a.settle)  # let the server read what was sent
        rss_flooded = rss_kib(a.pid)

    livez_during = None
    livez_back_after = None
    next_probe = flood_end
    deadline = flood_end + a.hold
    while time.monotonic() < deadline and (opened_at or livez_back_after is None):
        drain(0.05)
        now = time.monotonic()
        if livez_back_after is None and now >= next_probe:
            next_probe = now + a.probe_every
            answer = get(addr, "/livez", timeout=2)
            ok = answer is not None and answer[0] == 200
            if livez_during is None:
                livez_during = ok
            if ok:
                livez_back_after = round(time.monotonic() - flood_end, 2)
    still_open = len(opened_at)
    for s in list(opened_at):
        s.close()

    metrics = get(addr, "/metrics", timeout=10)
    samples = {}
    if metrics is not None:
        for line in metrics[1].splitlines():
            if line.startswith("envdrift_http_"):
                name, _, value = line.rpartition(" ")
                samples[name] = float(value)
    print(json.dumps({
        "connections": a.connections,
        "opened": opened,
        "connect_failed": connect_failed,
        "closed_within_%gs" % a.refused_within: closed["refused"],
        "closed_later": closed["timed_out"],
        "never_closed_within_%gs" % a.hold: still_open,
        "livez_answered_at_first_probe": livez_during,
        "livez_200_after_s": livez_back_after,
        "rss_kib_before": rss_before,
        "rss_kib_flooded": rss_flooded,
        "metrics": samples,
    }))


if __name__ == "__main__":
    main()
