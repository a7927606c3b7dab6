"""Round trip of the DDS link on loopback: a command out, its echo back as odometry.

A base process (`DdsBaseEndpoint`) echoes every command into an odometry message at once; the
learner (`DdsLink`) sends a command, then blocks until the echo is in (`wait_for_odometry`), and
times it on the wall clock. Measured back to back and paced at the control loop's worst case
(a command every 20 ms). Also measured: how long after SIGKILL of the base `alive()` turns False
(the participant lease, `DdsConfig.lease_duration_s`), and from starting the base process to
`wait_for_base` returning (interpreter start and package import included).

    python benchmarks/bench_hitl_link.py [--commands 500] [--kills 3]

Writes benchmarks/results/hitl_link.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.hitl.dds import DdsConfig, DdsLink  # noqa: E402
from socnav_mj.hitl.link import VelocityCommand  # noqa: E402

BASE = textwrap.dedent("""
    import sys, time
    from socnav_mj.hitl.dds import DdsBaseEndpoint, DdsConfig
    from socnav_mj.hitl.link import Odometry
    ep = DdsBaseEndpoint(DdsConfig(domain_id=int(sys.argv[1])))
    t0 = time.monotonic()
    while time.monotonic() - t0 < 300:
        cmd = ep.wait_command(0.01)
        t = time.monotonic() - t0
        ep.publish_clock(t)
        if cmd is not None or ep.commands_received == 0:
            ep.publish_odometry(Odometry(t, 0.0, 0.0, 0.0, *((cmd.vx, cmd.vy, cmd.wz) if cmd
                                                             else (0.0, 0.0, 0.0))))
    """)


def start_base(domain_id: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", BASE, str(domain_id)], cwd=ROOT)


def round_trips(link: DdsLink, n: int, period: float, first: int) -> list[float]:
    """Seconds from `send` to the echo being in, for n commands (each with its own vx)."""
    out = []
    for k in range(n):
        vx = 1e-4 * (first + k + 1)
        tick = time.perf_counter()
        link.send(VelocityCommand(vx, 0.0, 0.0))
        odom = link.latest()
        while odom is None or odom.vx != vx:
            odom = link.wait_for_odometry(timeout_wall=2.0)
            if odom is None:
                raise RuntimeError(f"command {k} got no echo within 2 s")
        out.append(time.perf_counter() - tick)
        time.sleep(max(0.0, period - (time.perf_counter() - tick)))
    return out


def summary_ms(xs: list[float]) -> dict[str, float]:
    s = sorted(xs)
    q = lambda p: s[min(len(s) - 1, int(p * len(s)))]  # noqa: E731
    return {"n": len(s), "median": round(1e3 * statistics.median(s), 3),
            "p90": round(1e3 * q(0.90), 3), "p99": round(1e3 * q(0.99), 3),
            "max": round(1e3 * s[-1], 3)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--commands", type=int, default=500)
    ap.add_argument("--kills", type=int, default=3)
    ap.add_argument("--domain", type=int, default=150 + os.getpid() % 80)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "hitl_link.json")
    args = ap.parse_args(argv)
    config = DdsConfig(domain_id=args.domain)
    startup, gone = [], []
    rtt: dict[str, list[float]] = {"back_to_back": [], "paced_20ms": []}
    for trial in range(max(1, args.kills)):
        link = DdsLink(config)
        t0 = time.perf_counter()
        proc = start_base(args.domain)
        try:
            link.wait_for_base(timeout_wall=60.0)
            startup.append(time.perf_counter() - t0)
            if trial == 0:
                rtt["back_to_back"] = round_trips(link, args.commands, 0.0, 0)
                rtt["paced_20ms"] = round_trips(link, max(1, args.commands // 2), 0.02,
                                                args.commands)
            os.kill(proc.pid, signal.SIGKILL)
            killed = time.perf_counter()
            while link.alive() and time.perf_counter() - killed < 30.0:
                time.sleep(0.005)
            gone.append(time.perf_counter() - killed)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=10)
            link.close()
    result = {
        "command": " ".join(["python benchmarks/bench_hitl_link.py",
                             *(sys.argv[1:] if argv is None else argv)]),
        "clock": "wall (time.perf_counter)",
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "transport": "Cyclone DDS on loopback, two processes",
        "lease_duration_s": config.lease_duration_s,
        "round_trip_ms": {name: summary_ms(xs) for name, xs in rtt.items()},
        "alive_false_after_sigkill_s": [round(x, 3) for x in gone],
        "base_start_to_matched_s": [round(x, 2) for x in startup],
    }
    text = json.dumps(result, indent=1)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
