"""`socnav-mj hitl ...`: the stand-in base and online adaptation on a base over a link.

    socnav-mj hitl standin [--time-scale 10] [--domain-id N] ...        (socnav_mj.hitl.standin)
    socnav-mj hitl adapt --method dsrl|policy_decorator --task Corridor5KeepLeft
        [--episodes 500] [--update-schedule episode] [--window 50] [--seeds 0] --out runs/hitl_kl
        [--resume] [--link inprocess|dds] [--domain-id N] [--interface lo] [--record]
        [--live [HOST:]PORT]
        [--base PATH] [--set key=value ...] [--settings FILE] [--json]

`hitl adapt` is `socnav-mj adapt`'s loop (`socnav_mj.pipeline.adapt.adapt`) with an env factory
that builds `HitlEnv`s on one link: the training env and the paired unsteered base take turns on
the same base, so the protocol's differences are "against the base on the same link". Defaults
are the paper's HITL experiment (baselines/hitl.toml [experiment]: 500 episodes, updates after
each episode, windows of 50); method hyperparameters are baselines/<method>.toml, then
hitl.toml's [methods.<method>], then `--set`. A checkpoint is written after every episode.

A fault (stale odometry, link down, a NaN action, a failed drive-back, SIGINT/SIGTERM) stops
the base and the run: the void episode is logged to `seed_<s>/faults.jsonl` (its recording kept
as `*_fault_<reason>.mcap`), nothing of it enters the replay or the logs, every finished episode
is in the last checkpoint, and `--resume` reruns the void episode. Exit status: 3 for a fault,
128 + signal for a signal. On the in-process link a resume is exact (the stand-in's state after
every episode pair is saved with the checkpoint), so an interrupted run gives the same logs as an
uninterrupted one; a real base simply continues where it stands.

Per seed, `link_timing.csv` has one row per episode and role (control period on the wall clock,
lateness of the control ticks and command latency on the link clock, odometry age, the first
command's response latency, drive-back time) and `link_timing.json` their summary.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from socnav_mj.argtypes import Distinct, nonneg_int, positive_int
from socnav_mj.hitl import standin
from socnav_mj.hitl.link import BaseLink
from socnav_mj.hitl.safety import HitlFault
from socnav_mj.hitl.settings import HitlSettings, load_settings

#: the stand-in's state after each episode pair (exact in-process resume), kept this many deep
SNAPSHOT_DIR = "inprocess_base"
SNAPSHOTS_KEPT = 3
HITL_RECORD = "hitl.json"
FAULT_EXIT = 3


def make_link(kind: str, settings: HitlSettings, seed: int = 0, domain_id: int = 0,
              interface: str | None = "lo", wait_s: float = 10.0,
              **dds: Any) -> BaseLink:
    """An in-process stand-in (seeded by the run seed) or a DDS link to a running base
    (`dds`: more `DdsConfig` fields, e.g. topic names, use_sim_time)."""
    if kind == "inprocess":
        from socnav_mj.hitl.sim import BaseConfig, InProcessLink, SimulatedBase

        return InProcessLink(SimulatedBase(BaseConfig.from_settings(
            settings.standin, seed=seed, start=settings.area.start_pose)))
    if kind == "dds":
        from socnav_mj.hitl.dds import DdsConfig, DdsLink

        link = DdsLink(DdsConfig(domain_id=domain_id, network_interface=interface, **dds))
        try:
            link.wait_for_base(timeout_wall=wait_s)
        except BaseException:
            link.close()
            raise
        return link
    raise ValueError(f"unknown link {kind!r}; choose 'inprocess' or 'dds'")


class HitlEnvFactory:
    """`env_factory` for `adapt()`: `adapt_seed` builds the training env first, then the paired
    base's; both get the one link. The env that plays last in each episode pair saves the
    in-process base's state (`snapshot_dir`), which an exact resume restores."""

    def __init__(self, link: BaseLink, settings: HitlSettings, seed_dir: Path, run_seed: int,
                 *, record: bool = False, paired: bool = True, snapshot_dir: Path | None = None) -> None:
        from socnav_mj.pipeline.adapt import train_seed

        self.link, self.settings, self.seed_dir = link, settings, seed_dir
        self.record, self.paired, self.snapshot_dir = record, paired, snapshot_dir
        self.first_seed = train_seed(run_seed, 0)
        self.calls = 0
        self.envs: list = []

    def episode_of(self, seed: int | None) -> int:
        if seed is None:
            raise ValueError("hitl adapt resets every episode with its seed")
        return int(seed) - self.first_seed

    def __call__(self, adapt_settings: Any):
        from socnav_mj.hitl.env import HitlEnv

        role = "train" if self.calls == 0 else "base"
        self.calls += 1
        last = role == "base" or not self.paired
        env = HitlEnv(adapt_settings.task, link=self.link, settings=self.settings,
                      on_fault="raise", log_dir=self.seed_dir, role=role,
                      episode_of=self.episode_of, record=self.record,
                      on_episode_end=self._snapshot if last and self.snapshot_dir else None)
        self.envs.append(env)
        return env

    def _snapshot(self, env: Any, episode: int, info: dict) -> None:
        folder = self.snapshot_dir
        folder.mkdir(parents=True, exist_ok=True)
        self.link.save_state(folder / f"after_{episode:05d}.npz")
        for old in sorted(folder.glob("after_*.npz"))[:-SNAPSHOTS_KEPT]:
            old.unlink(missing_ok=True)


def _checkpoint_episode(seed_dir: Path) -> int:
    """Episodes finished in the seed's checkpoint (0 without one)."""
    from socnav_mj.pipeline.adapt import CHECKPOINT_FORMAT
    from socnav_mj.pipeline.common import load_checkpoint

    path = seed_dir / "checkpoint.pt"
    return int(load_checkpoint(path, CHECKPOINT_FORMAT)["episode"]) if path.is_file() else 0


def _restore_snapshot(link: Any, seed_dir: Path, episodes: int) -> None:
    """Put the in-process base where it was when the checkpoint of `episodes` was written."""
    if episodes == 0:
        return
    path = seed_dir / SNAPSHOT_DIR / f"after_{episodes - 1:05d}.npz"
    if not path.is_file():
        raise FileNotFoundError(
            f"cannot resume {seed_dir} exactly on the in-process link: {path} (the stand-in's "
            f"state after episode {episodes - 1}) is missing")
    link.load_state(path)


def _void_start(seed_dir: Path) -> Path | None:
    """A seed folder holding run files but no checkpoint: its first episode was void (a fault
    before the first checkpoint). Its files move to `void_<n>/` (kept), so the seed can start."""
    from socnav_mj.pipeline.adapt import SEED_DATA
    from socnav_mj.pipeline.run_folder import RunFolder

    if not seed_dir.is_dir() or (seed_dir / "checkpoint.pt").exists():
        return None
    names = [n for n in (*SEED_DATA, "link_timing.csv", "link_timing.json")
             if (seed_dir / n).exists()]
    if not any(n in SEED_DATA for n in names):
        return None
    with RunFolder(seed_dir).acquire():  # refused while another process runs this seed
        n = 1
        while (seed_dir / f"void_{n}").exists():
            n += 1
        dest = seed_dir / f"void_{n}"
        dest.mkdir()
        for name in names:
            shutil.move(str(seed_dir / name), str(dest / name))
    return dest


def _trim_timing(seed_dir: Path, episodes: int) -> None:
    """On resume: drop the timing rows of episodes the resumed run redoes (faulted rows stay)."""
    path = seed_dir / "link_timing.csv"
    if not path.is_file():
        return
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        columns, rows = reader.fieldnames or [], list(reader)
    keep = [r for r in rows if int(r["episode"]) < episodes or r["fault"]]
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows(keep)


def timing_summary(seed_dir: Path) -> dict[str, Any]:
    """Summary of `link_timing.csv` per role: periods, lateness, latencies, drive-back times."""
    path = seed_dir / "link_timing.csv"
    if not path.is_file():
        return {}
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if not r["fault"]]

    def values(role_rows: list[dict[str, str]], key: str) -> np.ndarray:
        return np.array([float(r[key]) for r in role_rows if r[key] != ""])

    out: dict[str, Any] = {}
    for role in sorted({r["role"] for r in rows}):
        rr = [r for r in rows if r["role"] == role]
        entry: dict[str, Any] = {"episodes": len(rr)}
        for key in ("period_wall_mean", "period_wall_max", "tick_late_max", "cmd_latency_mean",
                    "cmd_latency_max", "odom_age_mean", "odom_age_max", "response_latency",
                    "reset_link_s", "reset_wall_s"):
            v = values(rr, key)
            if len(v):
                entry[key] = {"mean": round(float(v.mean()), 6), "p95": round(float(np.percentile(v, 95)), 6),
                              "max": round(float(v.max()), 6)}
        link_s, wall_s = values(rr, "episode_link_s").sum(), values(rr, "episode_wall_s").sum()
        entry["episode_link_s"] = round(float(link_s), 3)
        entry["episode_wall_s"] = round(float(wall_s), 3)
        entry["link_per_wall"] = round(float(link_s / wall_s), 3) if wall_s > 0 else None
        out[role] = entry
    return out


def _record(hs: HitlSettings, args: argparse.Namespace) -> dict[str, Any]:
    return {"settings": hs.to_dict(), "link": args.link,
            "dds": {"domain_id": args.domain_id, "interface": args.interface, **_dds_fields(args)}
            if args.link == "dds" else None}


def _dds_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The DdsConfig fields the command line sets besides domain and interface."""
    return {"cmd_vel_topic": args.cmd_vel_topic, "odom_topic": args.odom_topic,
            "odom_frame": args.odom_frame, "use_sim_time": not args.wall_clock,
            "peers": tuple(args.peer)}


def _check_record(seed_dir: Path, record: dict[str, Any], resume: bool) -> None:
    """hitl.json: the HITL settings of the run; a resume must use the same (the link may change)."""
    from socnav_mj.pipeline.adapt import SEED_DATA
    from socnav_mj.pipeline.common import ConfigMismatchError, RunDirError, atomic_write_json

    path = seed_dir / HITL_RECORD
    found = [n for n in SEED_DATA if (seed_dir / n).exists()]
    if not resume and found:  # adapt would refuse it too: say so before touching anything
        raise RunDirError(f"{seed_dir} already holds a run ({', '.join(found)}); pass --resume "
                          "to continue it or pick a new --out")
    if resume and not path.is_file():
        raise RunDirError(f"cannot resume {seed_dir} as a HITL run: it has no {HITL_RECORD} (a "
                          "simulated `socnav-mj adapt` run resumes with `socnav-mj adapt`)")
    if resume:
        old = json.loads(path.read_text())
        if old["settings"] != record["settings"]:
            diff = sorted(k for k in set(old["settings"]) | set(record["settings"])
                          if old["settings"].get(k) != record["settings"].get(k))
            raise ConfigMismatchError(f"cannot resume {seed_dir}: HITL settings differ in "
                                      f"{diff} (recorded in {path})")
        if old["link"] != record["link"]:
            print(f"socnav-mj hitl adapt: note: {seed_dir} ran on the {old['link']} link, "
                  f"resumes on {record['link']}", file=sys.stderr)
        return
    seed_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, record)


def _command_line(args: argparse.Namespace) -> list[str]:
    cmd = ["socnav-mj", "hitl", "adapt", "--method", args.method, "--task", args.task,
           "--seeds", *map(str, args.seeds), "--out", str(args.out), "--link", args.link]
    for flag, value in (("--episodes", args.episodes), ("--base", args.base),
                        ("--settings", args.settings),
                        ("--update-schedule", args.update_schedule), ("--window", args.window)):
        cmd += [flag, str(value)] if value is not None else []
    if args.link == "dds":
        cmd += ["--domain-id", str(args.domain_id), "--interface", str(args.interface),
                "--cmd-vel-topic", args.cmd_vel_topic, "--odom-topic", args.odom_topic,
                "--odom-frame", args.odom_frame]
        cmd += ["--wall-clock"] * args.wall_clock + [x for p in args.peer for x in ("--peer", p)]
    cmd += [x for o in args.set for x in ("--set", o)]
    cmd += ["--traj-window", str(args.traj_window), "--threads", str(args.threads)]
    cmd += ["--device", args.device] * (args.device is not None)
    cmd += ["--max-faults", str(args.max_faults)] * (args.max_faults > 0)
    cmd += ["--live", args.live] * (args.live is not None)
    return cmd + ["--record"] * args.record


def run_adapt(args: argparse.Namespace, *, progress: bool = True) -> dict[str, Any]:
    """`hitl adapt` without the printing; raises HitlFault on a fault."""
    from socnav_mj.algos.hparams import parse_set
    from socnav_mj.pipeline.adapt import AdaptSettings, adapt, load_base

    hs = load_settings(args.settings)
    ex = hs.experiment
    overrides = {**hs.methods.get(args.method, {}), **dict(parse_set(s) for s in args.set)}
    settings = AdaptSettings(
        task=args.task, method=args.method, base=args.base, robot="mecanum", dynamics=None,
        episodes=args.episodes or ex.episodes,
        update_schedule=args.update_schedule or ex.update_schedule, overrides=overrides,
        paired_base=True, traj_window=args.traj_window, checkpoint_minutes=1e9,
        checkpoint_every=1, threads=args.threads, device=args.device or "cpu")
    settings.method_config()  # a bad method, --set or TOML: fail before any link or folder
    window = args.window or ex.window
    out = Path(args.out)
    base = load_base(settings.base)
    record = _record(hs, args)
    view = _live_view(args)
    shared = None
    result: dict[str, Any] = {}
    try:
        if args.link == "dds":
            shared = _with_view(make_link("dds", hs, domain_id=args.domain_id,
                                          interface=None if args.interface == "auto" else args.interface,
                                          **_dds_fields(args)), view)
        for s in args.seeds:
            seed_dir = out / f"seed_{s}"
            if args.resume and (moved := _void_start(seed_dir)) is not None:
                print(f"socnav-mj hitl adapt: {seed_dir} had no checkpoint (its first episode "
                      f"was void); its files moved to {moved}, the seed starts afresh",
                      file=sys.stderr)
            resume = args.resume and (seed_dir / "checkpoint.pt").is_file()
            _check_record(seed_dir, record, resume)
            done = _checkpoint_episode(seed_dir) if resume else 0
            _trim_timing(seed_dir, done) if resume else None
            link = shared if shared is not None else _with_view(
                make_link("inprocess", hs, seed=s), view)
            snapshots = None
            if args.link == "inprocess":
                snapshots = seed_dir / SNAPSHOT_DIR
                if resume:
                    _restore_snapshot(link, seed_dir, done)
            factory = HitlEnvFactory(link, hs, seed_dir, s, record=args.record,
                                     snapshot_dir=snapshots)
            try:
                result = adapt(settings, [s], out, resume=resume, progress=progress,
                               window=min(window, settings.episodes), base=base,
                               env_factory=factory)
            finally:
                from socnav_mj.pipeline.common import atomic_write_json

                atomic_write_json(seed_dir / "link_timing.json", timing_summary(seed_dir))
                if link is not shared:
                    link.close()
            if result.get("stopped_by_signal"):
                break
    finally:
        if shared is not None:
            shared.close()
        if view is not None:
            view.close()
    return result


def _live_view(args: argparse.Namespace) -> Any:
    """The Foxglove live view of `--live` (None without it); its address is printed."""
    if args.live is None:
        return None
    from socnav_mj.hitl.live import LiveView, parse_address

    host, port = parse_address(args.live)
    view = LiveView(host, port, frame_id=args.odom_frame)
    print(f"socnav-mj hitl adapt: live view on {view.url} (Foxglove: Open connection)",
          file=sys.stderr, flush=True)
    return view


def _with_view(link: BaseLink, view: Any) -> BaseLink:
    if view is None:
        return link
    from socnav_mj.hitl.live import LiveLink

    return LiveLink(link, view)


def cmd_adapt(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    faults = 0
    while True:
        try:
            result = run_adapt(args, progress=not args.no_progress)
            break
        except HitlFault as fault:
            if fault.reason == "signal" or faults >= args.max_faults:
                return _report_fault(args, fault)
            faults += 1
            print(f"socnav-mj hitl adapt: {fault}; resuming ({faults} of --max-faults "
                  f"{args.max_faults})", file=sys.stderr)
            args.resume = True
    from socnav_mj.pipeline.run_folder import stopped_exit

    stopped = stopped_exit("hitl adapt", result, "; checkpoint written", _command_line(args),
                           args.json)
    if stopped is not None:
        return stopped
    result["wall_s"] = round(time.perf_counter() - t0, 3)
    result["faults_resumed"] = faults
    result["link_timing"] = {f"seed_{s}": timing_summary(Path(args.out) / f"seed_{s}")
                             for s in args.seeds}
    if args.json:
        print(json.dumps(result))
    else:
        from socnav_mj.eval.protocol import format_final

        print(f"{args.method} on {result.get('task')} over the {args.link} link, seeds "
              f"{args.seeds} -> {args.out}" + (f" ({faults} faults resumed)" if faults else ""))
        print(format_final(result))
    return 0


def _report_fault(args: argparse.Namespace, fault: HitlFault) -> int:
    """Say what stopped the run and how to continue it; the exit status."""
    ev = fault.event
    signum = None
    if ev.reason == "signal":
        from socnav_mj.hitl.safety import SIGNALS

        signum = SIGNALS.received
    print(f"socnav-mj hitl adapt: {fault}", file=sys.stderr)
    stop = (f"{ev.time_to_stop:.2f} s" if ev.time_to_stop is not None else "not observed")
    print(f"socnav-mj hitl adapt: base stopped (time to stop {stop}); episode {ev.episode} "
          f"({ev.role}) is void and logged in faults.jsonl; every finished episode is "
          f"checkpointed. Fix the cause, then {_resume_hint(args)}", file=sys.stderr)
    if args.json:
        print(json.dumps({"fault": ev.to_dict(), "out": str(args.out)}))
    return 128 + signum if signum else FAULT_EXIT


def _resume_hint(args: argparse.Namespace) -> str:
    from socnav_mj.pipeline.run_folder import resume_hint

    return resume_hint(_command_line(args))


def _live_arg(text: str) -> str:
    from socnav_mj.hitl.live import parse_address

    try:
        parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _device_arg(text: str) -> str:
    """`--device`, checked as every training command checks it (imports torch only when given)."""
    from socnav_mj.pipeline.common import device_arg

    return device_arg(text)


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `hitl` (standin, adapt) to the `socnav-mj` command line."""
    p = subparsers.add_parser("hitl", help="hardware in the loop: stand-in base, adaptation on a base",
                              description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="hitl_command", required=True)
    st = sub.add_parser("standin", help="run the MuJoCo stand-in base over DDS (real time or faster)",
                        description=standin.__doc__.split("\n\n")[0])
    standin.add_arguments(st)

    from socnav_mj.algos.registry import method_names  # no torch: `hitl standin` works without

    ad = sub.add_parser("adapt", help="online adaptation on a base over a link (paper Sec. VI)",
                        description=__doc__.split("\n\n")[0])
    ad.add_argument("--method", default="dsrl", choices=sorted(method_names("adaptation")))
    ad.add_argument("--task", required=True, help="e.g. Corridor5KeepLeft, Corridor5KeepRight")
    ad.add_argument("--base", default=None, help="base policy checkpoint (default: the shipped one)")
    ad.add_argument("--episodes", type=positive_int, default=None,
                    help="training episodes per seed (default: [experiment] episodes, 500)")
    ad.add_argument("--update-schedule", choices=["step", "episode"], default=None,
                    help="default: [experiment] update_schedule (episode: steps x utd updates "
                         "after each episode, the paper's HITL)")
    ad.add_argument("--window", type=positive_int, default=None,
                    help="episodes per protocol window (default: [experiment] window, 50)")
    ad.add_argument("--seeds", type=nonneg_int, nargs="+", default=[0], action=Distinct)
    ad.add_argument("--out", required=True, help="run directory (one seed_<s>/ per seed)")
    ad.add_argument("--resume", action="store_true", help="continue the runs found in --out")
    ad.add_argument("--link", choices=["inprocess", "dds"], default="inprocess",
                    help="inprocess: the stand-in in this process (deterministic); dds: a base "
                         "(the stand-in process or a real one) over ROS 2's DDS")
    ad.add_argument("--domain-id", type=nonneg_int, default=0, help="DDS domain (ROS_DOMAIN_ID)")
    ad.add_argument("--interface", default="lo", help="DDS network interface ('auto': Cyclone picks)")
    ad.add_argument("--cmd-vel-topic", default="cmd_vel", help="the base's velocity command topic")
    ad.add_argument("--odom-topic", default="odom",
                    help="the base's odometry topic (nav_msgs/Odometry, e.g. a localised pose)")
    ad.add_argument("--odom-frame", default="odom",
                    help="frame of the odometry pose and the markers ('map' for a localised pose)")
    ad.add_argument("--peer", action="append", default=[], metavar="ADDRESS",
                    help="the base's address for unicast discovery (networks without multicast)")
    ad.add_argument("--wall-clock", action="store_true",
                    help="the base publishes no /clock: the link clock is this machine's wall "
                         "clock (synchronise it with the base's, e.g. chrony)")
    ad.add_argument("--record", action="store_true",
                    help="write every episode to seed_<s>/recordings/<role>_<episode>.mcap")
    ad.add_argument("--live", type=_live_arg, default=None, metavar="[HOST:]PORT",
                    help="serve a Foxglove live view of the crowd, the robot and the status "
                         "(WebSocket; host default 127.0.0.1; e.g. 8765)")
    ad.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a method hyperparameter (after hitl.toml's [methods.<m>])")
    ad.add_argument("--settings", default=None, help="HITL settings TOML over baselines/hitl.toml")
    ad.add_argument("--traj-window", type=nonneg_int, default=100,
                    help="record trajectories (adapted and base) of the last N episodes")
    ad.add_argument("--threads", type=positive_int, default=1, help="torch threads (1: reproducible)")
    ad.add_argument("--device", type=_device_arg, default=None, metavar="cpu|cuda|cuda:N|auto",
                    help="where the agent and the base compute, as for `socnav-mj adapt` (default "
                         "cpu); the link, the env and the crowd stay on the CPU")
    ad.add_argument("--max-faults", type=nonneg_int, default=0,
                    help="resume automatically after up to N faults (signals always stop); for "
                         "the stand-in: a real base should be looked at after a fault (default 0)")
    ad.add_argument("--json", action="store_true")
    ad.add_argument("--no-progress", action="store_true")
    ad.set_defaults(func=cmd_adapt)
    return p

