"""Fault injection on the HITL task: time to stop, distance driven, and what data is kept.

Part 1 (in process, the stand-in on a simulated clock): the robot drives sideways at full speed
(0.5 m/s) on seed 0; at 1.0 s into the episode a fault is injected; measured on the link clock:
detection delay (fault -> safety layer), time to command (detection -> zero command), and from
the stand-in's *true* state (not odometry) the time to rest (< 0.02 m/s) after the fault and the
distance the robot drove after it.

Part 2 (`hitl adapt` on the in-process link, tiny DSRL, 3 episodes of at most 3 s): the same
faults injected during the second episode pair (at 6 s of link time, or in its training
episode's second step); then `--resume`. Kept: the finished episodes
in the checkpoint, the void episode in faults.jsonl, and whether the resumed logs equal an
uninterrupted run's.

Part 3 (over DDS, the stand-in process at x3): odometry paused (SIGUSR1), the stand-in killed
(SIGKILL), the stand-in stopped (SIGTERM: it stops its wheels itself): detection in link and wall
time.

    python benchmarks/bench_hitl_faults.py [--skip-dds]

Writes benchmarks/results/hitl_faults.json (docs/hitl.md has the table).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.hitl.env import HitlEnv  # noqa: E402
from socnav_mj.hitl.safety import HitlFault, SignalLatch  # noqa: E402
from socnav_mj.hitl.sim import InProcessLink, SimulatedBase  # noqa: E402
from socnav_mj.pipeline.run_folder import StopSignals  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "hitl_faults.json"
SIDEWAYS = np.array([0.0, 1.0])
INJECT_AT = 1.0
REST = 0.02


class TracedLink(InProcessLink):
    """In-process link that injects `fault(link)` at `at` and records the true speed."""

    def __init__(self, at: float, fault) -> None:
        super().__init__(SimulatedBase())
        self.at, self.fault, self.trace = at, fault, []
        self.injected_at: float | None = None

    def wait_until(self, t: float, timeout_wall: float = 5.0) -> bool:
        ok = super().wait_until(t, timeout_wall)
        truth = self.base.true_state()
        self.trace.append((truth.stamp, math.hypot(truth.vx, truth.vy), truth.x, truth.y))
        if self.fault is not None and self.now() >= self.at:
            fault, self.fault = self.fault, None
            self.injected_at = self.now()
            fault(self)
        return ok


FAULTS = {
    "stale_odometry (paused)": lambda link: setattr(link.base, "odometry_paused", True),
    "stale_odometry (delayed 0.75 s)": lambda link: setattr(link.base, "extra_latency", 0.75),
    "link_down (base process gone)": lambda link: link.kill(),
    "overrun (learner stalls 0.3 s)": None,  # the base runs on 0.3 s before a command
    "signal (SIGTERM)": lambda link: os.kill(os.getpid(), signal.SIGTERM),
    "bad_command (NaN action)": None,  # injected as the action
    "left_area (drives out)": None,  # the sideways drive leaves the area by itself
}


def part1() -> list[dict]:
    rows = []
    for name, fault in FAULTS.items():
        latch = SignalLatch()
        link = TracedLink(INJECT_AT, fault)
        with StopSignals():
            env = HitlEnv("Corridor5KeepLeft", link=link, signals=latch)
            env.reset(seed=0)
            t_fault = INJECT_AT if fault is not None else None
            info = {}
            for _ in range(60):
                action = SIDEWAYS
                if t_fault is None and link.now() >= INJECT_AT:
                    if name.startswith("bad_command"):
                        action, t_fault = np.array([math.nan, 0.0]), link.now()
                    elif name.startswith("overrun"):  # the learner stalls between tick and command
                        t_fault = link.now()
                        link.base.advance_to(t_fault + 0.3)
                _, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
            latch.uninstall()
        if link.injected_at is not None:
            t_fault = link.injected_at
        event = env.safety.events[-1]
        if t_fault is None:  # leaving the area: the "fault" is the detection itself
            t_fault = event.t_detect
        # let the real base run on (its watchdog acts where the link is down) and find rest
        t_end = link.base.time + 2.0
        while link.base.time < t_end:
            link.base.advance_to(link.base.time + 0.02)
            truth = link.base.true_state()
            link.trace.append((truth.stamp, math.hypot(truth.vx, truth.vy), truth.x, truth.y))
        trace = np.array(link.trace)
        after = trace[trace[:, 0] >= t_fault]
        moving = np.flatnonzero(after[:, 1] >= REST)
        t_rest = float(after[moving[-1] + 1, 0]) if len(moving) and moving[-1] + 1 < len(after) \
            else float(after[0, 0])
        i_fault = int(np.searchsorted(trace[:, 0], t_fault))
        i_rest = int(np.searchsorted(trace[:, 0], t_rest))
        path = trace[i_fault:i_rest + 1, 2:4]
        rows.append({
            "fault": name, "reason": event.reason, "episode_info_fault": info.get("fault"),
            "left_area": bool(info.get("left_area", False)),
            "detect_delay_s": round(event.t_detect - t_fault, 4),
            "time_to_command_s": None if event.time_to_command is None
            else round(event.time_to_command, 4),
            "time_to_stop_seen_s": None if event.time_to_stop is None
            else round(event.time_to_stop, 4),
            "time_to_rest_after_fault_s": round(t_rest - t_fault, 3),
            "distance_after_fault_m": round(float(np.sum(np.linalg.norm(np.diff(path, axis=0),
                                                                        axis=1))), 3),
            "speed_at_fault_m_s": round(float(trace[max(i_fault - 1, 0), 1]), 3),
        })
        print(json.dumps(rows[-1]), flush=True)
    return rows


# -- part 2: hitl adapt ---------------------------------------------------------------------

TINY = ["learning_starts=10", "batch_size=8", "hidden=[16,16]", "embed_dim=8"]


def _argv(base: Path, settings: Path, out: Path, *extra: str) -> list[str]:
    return ["hitl", "adapt", "--method", "dsrl", "--task", "Corridor5KeepLeft", "--episodes", "3",
            "--seeds", "0", "--out", str(out), "--base", str(base), "--settings", str(settings),
            "--no-progress", *[x for s in TINY for x in ("--set", s)], *extra]


def _rows(path: Path) -> list[dict]:
    drop = {"env_s", "act_s", "update_s", "wall_s"}
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def part2(tmp: Path) -> list[dict]:
    import torch

    from socnav_mj.cli import build_parser
    from socnav_mj.diffusion import DiffusionConfig, DiffusionPolicy
    from socnav_mj.hitl import cli as hitl_cli
    from socnav_mj.nets import GraphEncoder
    from socnav_mj.pipeline.adapt import CHECKPOINT_FORMAT
    from socnav_mj.pipeline.common import load_checkpoint

    torch.manual_seed(0)
    enc = {"robot_dim": 5, "ped_dim": 4, "embed_dim": 8, "heads": 2, "num_layers": 1}
    base = tmp / "base.pt"
    DiffusionPolicy(GraphEncoder(**enc), 16, DiffusionConfig(hidden_dim=32),
                    encoder_config=enc).save(base)
    settings = tmp / "short.toml"
    settings.write_text("[experiment]\ntime_limit = 3.0\n")

    def run(out: Path, *extra: str) -> dict:
        return hitl_cli.run_adapt(build_parser().parse_args(_argv(base, settings, out, *extra)),
                                  progress=False)

    run(tmp / "ref")
    ref = tmp / "ref" / "seed_0"
    make, step = hitl_cli.make_link, HitlEnv.step
    rows = []
    for name, fault in FAULTS.items():
        if name.startswith("left_area"):
            continue  # an outcome: the run goes on
        out = tmp / f"run_{len(rows)}"

        def faulty(*a, _fault=fault, **k):
            link = make(*a, **k)
            traced = TracedLink(6.0, _fault)  # link time 6 s: in the second episode pair
            traced.base = link.base
            return traced

        def faulty_step(self, action, _name=name):
            if self.role == "train" and self._episode == 1 and self.task.step_count == 1:
                if _name.startswith("bad_command"):
                    action = np.array([math.nan, 0.0])
                elif _name.startswith("overrun"):
                    self.link.base.advance_to(self.link.now() + 0.3)
            return step(self, action)

        hitl_cli.make_link = faulty
        HitlEnv.step = faulty_step
        error = None
        try:
            with StopSignals():
                run(out)
        except HitlFault as exc:
            error = exc
        finally:
            hitl_cli.make_link, HitlEnv.step = make, step
            from socnav_mj.hitl.safety import SIGNALS

            SIGNALS.clear()
        seed_dir = out / "seed_0"
        ckpt = seed_dir / "checkpoint.pt"
        kept = load_checkpoint(ckpt, CHECKPOINT_FORMAT)["episode"] if ckpt.exists() else 0
        faults = [json.loads(x) for x in (seed_dir / "faults.jsonl").read_text().splitlines()] \
            if (seed_dir / "faults.jsonl").exists() else []
        run(out, "--resume")
        same = all(_rows(ref / n) == _rows(seed_dir / n)
                   for n in ("episodes.csv", "base_episodes.csv"))
        rows.append({"fault": name, "raised": None if error is None else error.reason,
                     "void_episode": None if error is None else
                     f"{error.event.episode} ({error.event.role})",
                     "episodes_checkpointed": kept, "faults_logged": len(faults),
                     "resumed_equals_uninterrupted": same})
        print(json.dumps(rows[-1]), flush=True)
    return rows


# -- part 3: over DDS ----------------------------------------------------------------------------

def part3() -> list[dict]:
    from socnav_mj.hitl.dds import DdsConfig, DdsLink

    rows = []
    for name, sig in (("stale_odometry (SIGUSR1: odometry paused)", signal.SIGUSR1),
                      ("link_down (SIGKILL: stand-in killed)", signal.SIGKILL),
                      ("link_down (SIGTERM: stand-in stops itself)", signal.SIGTERM)):
        domain = 80 + len(rows)
        proc = subprocess.Popen(
            [sys.executable, "-m", "socnav_mj.cli", "hitl", "standin", "--time-scale", "3",
             "--domain-id", str(domain), "--json"], cwd=ROOT, stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL, text=True, env=dict(os.environ, OMP_NUM_THREADS="1"))
        link = DdsLink(DdsConfig(domain_id=domain))
        latch = SignalLatch()
        try:
            link.wait_for_base(timeout_wall=60)
            env = HitlEnv("Corridor5KeepLeft", link=link, signals=latch)
            env.reset(seed=0)
            for _ in range(4):
                env.step(SIDEWAYS)
            t_link, t_wall = link.now(), time.time()
            proc.send_signal(sig)
            info = {}
            for _ in range(40):
                _, _, terminated, truncated, info = env.step(SIDEWAYS)
                if terminated or truncated:
                    break
            event = env.safety.events[-1]
            rows.append({"fault": name, "reason": info.get("fault"),
                         "detect_delay_link_s": round(event.t_detect - t_link, 3),
                         "detect_delay_wall_s": round(event.wall_time - t_wall, 3),
                         "step_returned_wall_s": round(time.time() - t_wall, 3),
                         "time_to_command_s": event.time_to_command,
                         "time_to_stop_seen_s": event.time_to_stop})
        finally:
            latch.uninstall()
            link.close()
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            out, _ = proc.communicate(timeout=60)
        if sig == signal.SIGTERM and out.strip():
            summary = json.loads(out.strip().splitlines()[-1])
            rows[-1]["standin_at_rest_after_stop"] = summary["at_rest_after_stop"]
            rows[-1]["standin_final_speed_m_s"] = summary["final_speed"]
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--skip-dds", action="store_true")
    args = parser.parse_args()
    t0 = time.perf_counter()
    result = {"command": "python benchmarks/bench_hitl_faults.py" + " --skip-dds" * args.skip_dds,
              "machine": platform.machine(), "cpus": os.cpu_count(),
              "load_average_start": os.getloadavg(),
              "injected_at_s": INJECT_AT, "rest_below_m_s": REST,
              "in_process": part1()}
    with tempfile.TemporaryDirectory() as tmp:
        result["adapt"] = part2(Path(tmp))
    if not args.skip_dds:
        result["dds"] = part3()
    result["load_average_end"] = os.getloadavg()
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {OUT.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
