"""`socnav-mj hitl standin`: a separate process that plays the base over DDS, real time or faster.

    socnav-mj hitl standin [--dynamics hitl_base] [--time-scale 10] [--odom-rate 50]
        [--latency 0.02] [--jitter 0.005] [--pose-noise 0.005] [--watchdog 0.5]
        [--clock-rate 100] [--domain-id N] [--interface lo] [--seed S] [--duration T] [--json]

The process runs `SimulatedBase` (the MuJoCo rover, no rendering) in steps of one clock period
(10 ms of simulated time at `--clock-rate 100`): it takes the newest cmd_vel, steps the physics
(firmware, watchdog and odometry sampling on their own ticks), publishes the odometry samples
whose delivery time has come and then `/clock`, and sleeps until the wall clock catches up with
`simulated time / time_scale`; when it falls more than 20 ms behind it goes on from there (a
"slip", counted) rather than racing to catch up, so the link clock never runs faster than asked. Everything on the learner's side runs on that `/clock` (the link
clock), so a time-scaled run behaves like a real-time one, only faster, as long as the learner
keeps up (its inference time counts `time_scale` times on the link clock; `hitl adapt` measures
it). When the process cannot keep up with `--time-scale` it runs as fast as it can and reports
the scale it reached.

The 10 ms clock period divides the 0.25 s control period and the 20 ms odometry period, so
control ticks fall on clock ticks exactly.

SIGINT/SIGTERM end it cleanly: the wheels are commanded to zero and the rover is stepped (and
published) until it is at rest, at most 2 s of simulated time. Fault injection for tests and
drills: SIGUSR1 pauses/resumes odometry (a localisation stall), SIGUSR2 adds/removes
`--fault-latency` seconds of odometry delay (a congested network).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from dataclasses import asdict
from types import FrameType
from typing import Any

from socnav_mj.argtypes import nonneg_int, positive_float
from socnav_mj.hitl.link import VelocityCommand
from socnav_mj.hitl.sim import BaseConfig, SimulatedBase

#: wall seconds behind schedule after which the schedule restarts from now (a slip) instead of
#: running flat out to catch up, which would make the link clock race ahead of the learner
MAX_LAG = 0.02
#: after a stop signal, the rover is stepped until at rest, at most this long (simulated s)
STOP_TIMEOUT = 2.0
STOP_SPEED = 0.01


class _Signals:
    """SIGINT/SIGTERM: stop; SIGUSR1/SIGUSR2: the fault-injection toggles (main thread only)."""

    def __init__(self) -> None:
        self.stop: int | None = None
        self.pause = False
        self.delay = False
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        if signum in (signal.SIGINT, signal.SIGTERM):
            self.stop = signum
        elif signum == signal.SIGUSR1:
            self.pause = not self.pause
        elif signum == signal.SIGUSR2:
            self.delay = not self.delay

    def __enter__(self) -> _Signals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def run_standin(base_config: BaseConfig, dds_config: Any, *, time_scale: float = 1.0,
                clock_rate: float = 100.0, duration: float | None = None,
                fault_latency: float = 1.0, log=sys.stderr) -> dict[str, Any]:
    """Run the stand-in until a stop signal (or `duration` simulated seconds); returns a summary."""
    from socnav_mj.hitl.dds import DdsBaseEndpoint

    if not (math.isfinite(time_scale) and time_scale > 0):
        raise ValueError(f"time_scale must be a finite number > 0, got {time_scale!r}")
    base = SimulatedBase(base_config)
    period = 1.0 / clock_rate
    steps = round(period / base.dt)
    if steps < 1 or abs(steps * base.dt - period) > 1e-9:
        raise ValueError(f"--clock-rate {clock_rate} Hz: its period is not a whole number of "
                         f"physics steps ({base.dt} s)")
    endpoint = DdsBaseEndpoint(dds_config)
    lag_max = 0.0
    slips = 0
    published = 0
    stopped_at_rest = None
    with _Signals() as sig:
        print(f"socnav-mj hitl standin: ready on DDS domain {dds_config.domain_id} (interface "
              f"{dds_config.network_interface!r}), dynamics {base_config.dynamics!r}, time scale "
              f"{time_scale:g}", file=log, flush=True)
        wall0, sim0 = time.monotonic(), base.time
        wall_start = wall0
        try:
            while sig.stop is None and (duration is None or base.time < duration - 1e-9):
                base.odometry_paused = sig.pause
                base.extra_latency = fault_latency if sig.delay else 0.0
                cmd = endpoint.poll_command()
                if cmd is not None:
                    base.command(cmd)
                base.advance_to(base.time + period)
                for odom in base.deliver():
                    endpoint.publish_odometry(odom)
                    published += 1
                endpoint.publish_clock(base.time)
                delay = wall0 + (base.time - sim0) / time_scale - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif -delay > MAX_LAG:  # fell behind: go on from here, never rush to catch up
                    lag_max = max(lag_max, -delay)
                    slips += 1
                    wall0, sim0 = time.monotonic(), base.time
        finally:
            wall = time.monotonic() - wall_start
            sim = base.time
            # clean exit: wheels to zero, and the rover stepped until it is at rest
            base.command(VelocityCommand.stop())
            base.odometry_paused, base.extra_latency = False, 0.0
            t_end = base.time + STOP_TIMEOUT
            while base.time < t_end:
                base.advance_to(base.time + period)
                for odom in base.deliver():
                    endpoint.publish_odometry(odom)
                endpoint.publish_clock(base.time)
                if base.speed() < STOP_SPEED:
                    stopped_at_rest = base.time
                    break
            endpoint.close()
    return {
        "stopped_by_signal": sig.stop, "sim_s": round(sim, 3), "wall_s": round(wall, 3),
        "time_scale": time_scale, "achieved_scale": round(sim / wall, 3) if wall > 0 else None,
        "max_lag_wall_s": round(lag_max, 4), "slips": slips, "odometry_published": published,
        "at_rest_after_stop": stopped_at_rest is not None,
        "final_speed": round(base.speed(), 4), **base.stats,
        "config": asdict(base_config),
    }


def cmd_standin(args: argparse.Namespace) -> int:
    from socnav_mj.hitl.dds import DdsConfig
    from socnav_mj.hitl.settings import load_settings

    hs = load_settings(args.settings)
    st = hs.standin
    pick = lambda value, default: default if value is None else value  # noqa: E731
    config = BaseConfig(
        dynamics=pick(args.dynamics, st.dynamics), firmware_rate=st.firmware_rate,
        odom_rate=pick(args.odom_rate, st.odom_rate), latency=pick(args.latency, st.latency),
        jitter=pick(args.jitter, st.jitter), pose_noise=pick(args.pose_noise, st.pose_noise),
        watchdog=pick(args.watchdog, st.watchdog), seed=args.seed,
        start=tuple(hs.area.start_pose))
    dds = DdsConfig(domain_id=args.domain_id,
                    network_interface=None if args.interface == "auto" else args.interface)
    summary = run_standin(config, dds, time_scale=args.time_scale, clock_rate=args.clock_rate,
                          duration=args.duration, fault_latency=args.fault_latency)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"stand-in ran {summary['sim_s']:.1f} s simulated in {summary['wall_s']:.1f} s "
              f"(x{summary['achieved_scale']} of x{args.time_scale:g} asked), "
              f"{summary['commands']} commands, {summary['watchdog_trips']} watchdog trips, "
              f"stopped {'at rest' if summary['at_rest_after_stop'] else 'NOT at rest'}")
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dynamics", default=None, help="dynamics profile (default: [standin] of "
                   "the settings, hitl_base)")
    p.add_argument("--time-scale", type=positive_float, default=1.0,
                   help="simulated seconds per wall second (1: real time)")
    p.add_argument("--odom-rate", type=positive_float, default=None, help="odometry rate [Hz]")
    p.add_argument("--latency", type=float, default=None, help="odometry latency [s]")
    p.add_argument("--jitter", type=float, default=None, help="odometry jitter (+-) [s]")
    p.add_argument("--pose-noise", type=float, default=None, help="pose noise std [m, rad]")
    p.add_argument("--watchdog", type=positive_float, default=None,
                   help="seconds without cmd_vel before the wheels stop")
    p.add_argument("--clock-rate", type=positive_float, default=100.0,
                   help="/clock rate [Hz, simulated]; its period must divide 0.25 s")
    p.add_argument("--fault-latency", type=positive_float, default=1.0,
                   help="odometry delay SIGUSR2 adds [s]")
    p.add_argument("--domain-id", type=nonneg_int, default=0)
    p.add_argument("--interface", default="lo", help="network interface ('auto': Cyclone picks)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="seed of the noise and jitter")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="stop after this many simulated seconds")
    p.add_argument("--settings", default=None, help="HITL settings TOML over baselines/hitl.toml")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_standin)
