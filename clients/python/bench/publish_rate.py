"""How fast the Python client publishes, to a Zenoh subscriber on loopback (no daemon).

    .venv/bin/python clients/python/bench/publish_rate.py [--steps 20000] [--batch 256]

Reports steps/s for the three ways to publish: state+action (two JSON messages per step), one
JSON step message, and binary batches. The subscriber counts what arrives, so the figure is
delivered steps, not just puts. Bounded: each mode publishes --steps steps once.
"""

from __future__ import annotations

import argparse
import socket
import threading
import time

import zenoh

from envdrift_client import Publisher, zenoh_config


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--batch", type=int, default=256)
    args = ap.parse_args()
    port = free_port()
    listener = zenoh.open(zenoh_config([], listen=[f"tcp/127.0.0.1:{port}"]))
    lock = threading.Lock()
    got = {"n": 0}

    def count(sample: zenoh.Sample) -> None:
        with lock:
            got["n"] += 1

    sub = listener.declare_subscriber("bench/**", count)
    obs, action = [0.1, -0.2, 0.3], [0.5]
    n = args.steps
    with Publisher("bench-1", prefix="bench", connect=[f"tcp/127.0.0.1:{port}"]) as pub:
        assert pub.wait_for_subscriber(("state", "action", "step"))

        def measure(name: str, expected_msgs: int, body) -> None:
            with lock:
                got["n"] = 0
            t0 = time.perf_counter()
            body()
            deadline = time.monotonic() + 60
            while got["n"] < expected_msgs and time.monotonic() < deadline:
                time.sleep(0.001)
            dt = time.perf_counter() - t0
            print(f"{name:<28} {n / dt:>10,.0f} steps/s  ({got['n']}/{expected_msgs} messages arrived)")

        t_base = [0]

        def state_action() -> None:
            b = t_base[0]
            pub.state(b, obs, episode_start=True)
            for t in range(b, b + n):
                pub.action(t, action)
                pub.state(t + 1, obs, reward=-1.0)
            t_base[0] = b + n + 1

        def steps_json() -> None:
            for t in range(n):
                pub.step(obs, action, -1.0, obs, t=t)

        def steps_binary() -> None:
            for start in range(0, n, args.batch):
                pub.steps([{"obs": obs, "action": action, "reward": -1.0, "next_obs": obs,
                            "t": n + t} for t in range(start, min(n, start + args.batch))])

        measure("state + action (JSON)", 2 * n + 1, state_action)
        measure("step (JSON)", n, steps_json)
        measure(f"steps, binary x{args.batch}", -(-n // args.batch), steps_binary)
    sub.undeclare()
    listener.close()


if __name__ == "__main__":
    main()
