"""Env throughput against references measured in the same run, on the same crowds.

For each task and robot the same seeded episodes (test seeds from 1000, uniform random actions,
one episode ending at its collision, success or time limit) are timed by every loop below, loop
after loop within each episode so that a burst of load on the shared machine hits all of them
alike; over several rounds each episode keeps its fastest time per loop:

  - `env`: `SocNavEnv.step`, the env itself (resets timed apart, `reset_us`);
  - `gym`: the same episodes through `gymnasium.make` (TimeLimit, OrderEnforcing and
    PassiveEnvChecker wrappers);
  - `navground`: navground's own world loop of the same crowd: an ORCA world with CrowdNav's
    settings and the same number of agents (`Crowd(model="orca_navground")`, the v0 crowd),
    started from each episode's layout and updated for as many steps as the episode had
    (`bench_crowd.time_navground`), bare `world.update(dt)` only;
  - `crowd` and `physics`: the task's own crowd step alone on the same layouts, and the robot's
    controller and MuJoCo substeps alone under the same commands: the floor under an env step;
  - CrowdNav's own env (`crowd_sim.envs.crowd_sim.CrowdSim`, ORCA humans, the same random
    actions) where `crowd_sim` and `rvo2` import; otherwise its steps per second recorded on
    this machine kind (not this run) are quoted, marked as such.

Times are process CPU time (other jobs on the 2-core machine do not count against a loop), the
clock's own cost (a system call here, a few us) taken off every timed block. The full run also
times a fresh process's first env step with an empty and with a warm numba cache.

    python benchmarks/bench_env.py [--quick] [--rounds 5] [--out benchmarks/results/env.json]

`run(quick=False)` returns the result dict (and writes nothing): what another harness calls.
`main(argv)` is the command line (it parses `argv`, by default this process's arguments, and
writes the JSON).
"""

from __future__ import annotations

import argparse
import configparser
import json
import os
import platform
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
for path in (ROOT, HERE):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))
os.environ.setdefault("MUJOCO_GL", "disable")  # no rendering here
for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import gymnasium  # noqa: E402
import mujoco  # noqa: E402
from bench_crowd import time_navground  # noqa: E402

import socnav_mj  # noqa: E402,F401  (registers the gymnasium ids)
from socnav_mj.crowd.pedestrians import Crowd  # noqa: E402
from socnav_mj.gym import SocNavEnv  # noqa: E402

RESULTS = HERE / "results" / "env.json"
CLOCK = time.process_time

#: CrowdNav's env steps per second (its crowd_sim env, ORCA humans, random holonomic actions)
#: measured on this machine kind when crowd_sim was installed; quoted where it does not import
CROWDNAV_RECORDED = {"Circle15": 500.0, "Square30": 175.0}
#: the CrowdNav scenario of a task (tasks without one get no CrowdNav comparison)
CROWDNAV_SCENARIO = {"Circle15": ("circle_crossing", 15), "Square30": ("square_crossing", 30)}

#: (task, robot) rows; the v1 tasks (CrowdNav-exact crowd) and the v0 crowd (navground ORCA)
ROWS = [("Circle15-v1", "holonomic"), ("Corridor5-v1", "holonomic"), ("Square30-v1", "holonomic"),
        ("Circle15-v0", "holonomic"), ("Corridor5-v0", "holonomic"),
        ("Circle15-v1", "mecanum"), ("Corridor5-v1", "mecanum")]
QUICK_ROWS = [("Circle15-v1", "holonomic"), ("Corridor5-v1", "holonomic"),
              ("Circle15-v1", "mecanum")]


def clock_overhead(samples: int = 2000) -> float:
    """Seconds one CLOCK() call adds to a timed block (median of back-to-back calls)."""
    deltas = []
    for _ in range(samples):
        t0 = CLOCK()
        deltas.append(CLOCK() - t0)
    return float(np.median(deltas))


@dataclass
class Episode:
    seed: int
    actions: np.ndarray  # (120, 2) float32
    length: int = 0
    starts: np.ndarray | None = None
    goals: np.ndarray | None = None


def _episodes(env: SocNavEnv, count: int) -> list[Episode]:
    """Seeds, actions, lengths and layouts of the timed episodes (one untimed pass)."""
    out = []
    for k in range(count):
        seed = 1000 + k
        ep = Episode(seed, np.random.default_rng(seed).uniform(-1, 1, (env.config.max_steps, 2))
                     .astype(np.float32))
        env.reset(seed=seed)
        ep.starts = env.task.scenario.ped_starts.copy()
        ep.goals = env.task.scenario.ped_goals.copy()
        for a in ep.actions:
            ep.length += 1
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                break
        out.append(ep)
    return out


def _time_env(env, ep: Episode, overhead: float) -> tuple[float, float]:
    """(step seconds, reset seconds) of one episode, the clock's cost taken off."""
    t0 = CLOCK()
    env.reset(seed=ep.seed)
    t1 = CLOCK()
    for a in ep.actions[: ep.length]:
        env.step(a)
    t2 = CLOCK()
    return t2 - t1 - overhead, t1 - t0 - overhead


def _commands(actions: np.ndarray, vmax: float) -> list[np.ndarray]:
    """The velocity commands the task makes of `actions` (clipped, scaled, speed-capped)."""
    out = []
    for ax, ay in np.clip(actions.astype(np.float64), -1.0, 1.0) * vmax:
        speed = float(np.hypot(ax, ay))
        scale = vmax / speed if speed > vmax else 1.0
        out.append(np.array((ax * scale, ay * scale)))
    return out


def _time_crowd_and_physics(env: SocNavEnv, ep: Episode, overhead: float) -> tuple[float, float]:
    """(the task's crowd step alone, the robot's controller and substeps alone) of one episode's
    layout, commands and length, in seconds."""
    task, physics = env.task, env.physics
    crowd, robot = task.crowd, task.robot
    m, d, nsub = physics.model.ptr, physics.data.ptr, env._n_substeps
    commands = _commands(ep.actions[: ep.length], task.max_speed)
    env.reset(seed=ep.seed)
    t0 = CLOCK()
    for command in commands:
        robot.apply_command(physics, command)
        mujoco.mj_step(m, d, nsub)
    physics_s = CLOCK() - t0 - overhead
    crowd.reset(ep.starts, ep.goals)
    state = task.robot_state
    t0 = CLOCK()
    for _ in range(ep.length):
        crowd.step(env.config.control_dt, state.position, state.velocity)
    crowd_s = CLOCK() - t0 - overhead
    return crowd_s, physics_s


def _time_navground(reference: Crowd, ep: Episode, overhead: float) -> float:
    """Seconds of navground's bare world update over one episode's layout and length."""
    _, update = time_navground(reference, ep.starts, ep.goals, steps=ep.length)
    return update * ep.length - overhead


FIRST_STEP = """
import time, warnings
warnings.simplefilter("ignore")
import numpy as np
t0 = time.perf_counter()
from socnav_mj.gym import SocNavEnv
env = SocNavEnv("{task}", robot="holonomic")
env.reset(seed=1000)
env.step(np.zeros(2, dtype=np.float32))
print(time.perf_counter() - t0)
"""


def first_step_seconds(task: str) -> dict[str, float]:
    """Wall seconds from `import` to the first env step of `task` in a new process: with an
    empty numba cache (every kernel compiled) and with the cache that run wrote (loaded)."""
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": str(ROOT)}
        runs = [float(subprocess.run([sys.executable, "-c", FIRST_STEP.format(task=task)],
                                     env=env, check=True, capture_output=True, text=True,
                                     timeout=600).stdout) for _ in range(2)]
    return {"compile": round(runs[0], 2), "cached": round(runs[1], 2)}


# -- CrowdNav's own env, where it is installed ---------------------------------------------------
def crowdnav_env(scenario: str, humans: int):
    """CrowdNav's `CrowdSim` with its default env config, ORCA humans, an invisible holonomic
    robot, 30 s episodes; None when crowd_sim (or rvo2) does not import here."""
    try:
        from crowd_sim.envs.crowd_sim import CrowdSim
        from crowd_sim.envs.utils.action import ActionXY
        from crowd_sim.envs.utils.robot import Robot
    except ImportError:
        return None
    config = configparser.RawConfigParser()
    config.read_dict({
        "env": {"time_limit": "30", "time_step": "0.25", "val_size": "100", "test_size": "500",
                "randomize_attributes": "false"},
        "reward": {"success_reward": "1", "collision_penalty": "-0.25", "discomfort_dist": "0.2",
                   "discomfort_penalty_factor": "0.5"},
        "sim": {"train_val_sim": scenario, "test_sim": scenario, "square_width": "10",
                "circle_radius": "4", "human_num": str(humans)},
        "humans": {"visible": "true", "policy": "orca", "radius": "0.3", "v_pref": "1",
                   "sensor": "coordinates"},
        "robot": {"visible": "false", "policy": "orca", "radius": "0.3", "v_pref": "1",
                  "sensor": "coordinates"},
    })
    env = CrowdSim()
    env.configure(config)
    env.set_robot(Robot(config, "robot"))
    return env, ActionXY


def _time_crowdnav(crowdnav, case: int, ep: Episode, overhead: float) -> tuple[float, int]:
    """(step seconds, steps) of CrowdNav's env on its test case `case` (= seed 1000 + case)."""
    env, action_xy = crowdnav
    env.reset("test", test_case=case)
    actions = [action_xy(float(a[0]), float(a[1])) for a in ep.actions]
    steps = 0
    t0 = CLOCK()
    for a in actions:
        steps += 1
        _, _, done, _ = env.step(a)
        if done:
            break
    return CLOCK() - t0 - overhead, steps


# -- one row -----------------------------------------------------------------------------------
class Row:
    """The loops of one (task, robot) pair, built once and timed round after round."""

    def __init__(self, task: str, robot: str, episodes: int) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # gymnasium: v0 is out of date
            self.env = SocNavEnv(task, robot=robot)
            self.gym = gymnasium.make(f"socnav_mj/{task}", robot=robot)
        self.task, self.robot = task, robot
        self.name = task.split("-")[0]
        cfg = self.env.config
        self.reference = Crowd(model="orca_navground", ped_radius=cfg.pedestrian_radius)
        self.episodes = _episodes(self.env, episodes)
        self.steps = sum(ep.length for ep in self.episodes)
        scenario = CROWDNAV_SCENARIO.get(self.name)
        self.crowdnav = (crowdnav_env(*scenario) if scenario and robot == "holonomic"
                         and cfg.num_pedestrians == scenario[1] else None)
        self.fastest: dict[str, np.ndarray] = {}  # per loop: each episode's fastest seconds
        self.crowdnav_lengths = [0] * len(self.episodes)

    def round(self, overhead: float) -> None:
        """Every loop on every episode, episode by episode (a burst of load hits all loops of
        an episode alike); each episode keeps its fastest time per loop over the rounds."""
        for k, ep in enumerate(self.episodes):
            t: dict[str, float] = {}
            t["env"], t["reset"] = _time_env(self.env, ep, overhead)
            t["gym"], _ = _time_env(self.gym, ep, overhead)
            t["navground"] = _time_navground(self.reference, ep, overhead)
            t["crowd"], t["physics"] = _time_crowd_and_physics(self.env, ep, overhead)
            if self.crowdnav is not None:
                t["crowdnav"], self.crowdnav_lengths[k] = _time_crowdnav(self.crowdnav, k, ep,
                                                                         overhead)
            for key, value in t.items():
                best = self.fastest.setdefault(key, np.full(len(self.episodes), np.inf))
                best[k] = min(best[k], value)

    @property
    def best(self) -> dict[str, float]:
        """Seconds per step of each loop (per reset for "reset"), from the fastest episodes."""
        out = {}
        for key, times in self.fastest.items():
            steps = (len(self.episodes) if key == "reset" else
                     sum(self.crowdnav_lengths) if key == "crowdnav" else self.steps)
            out[key] = float(times.sum()) / steps
        return out

    def result(self) -> dict:
        b = self.best
        us = {k: v * 1e6 for k, v in b.items()}
        per_episode = self.steps / len(self.episodes)
        with_resets = b["env"] + b["reset"] / per_episode
        row = {
            "task": self.task, "robot": self.robot,
            "pedestrians": self.env.config.num_pedestrians,
            "crowd_model": self.env.config.crowd["model"],
            "episodes": len(self.episodes), "steps": self.steps,
            "env_step_us": round(us["env"], 2),
            "env_steps_per_s": round(1.0 / b["env"], 1),
            "reset_us": round(us["reset"], 1),
            "env_steps_per_s_with_resets": round(1.0 / with_resets, 1),
            "gym_step_us": round(us["gym"], 2),
            "navground_update_us": round(us["navground"], 2),
            "crowd_step_us": round(us["crowd"], 2),
            "physics_us": round(us["physics"], 2),
            # the ratios: each numerator and denominator from the same rounds
            "env_vs_navground_update": round(b["navground"] / b["env"], 3),
            "crowd_vs_navground_update": round(b["crowd"] / b["navground"], 3),
            "gym_wrapper_cost": round(b["gym"] / b["env"] - 1.0, 3),
            "env_vs_physics_crowd": round(b["env"] / (b["physics"] + b["crowd"]), 3),
        }
        if "crowdnav" in b:
            row["crowdnav_step_us"] = round(us["crowdnav"], 1)
            row["crowdnav_steps"] = sum(self.crowdnav_lengths)
            row["vs_crowdnav_env"] = round(b["crowdnav"] / b["env"], 2)
        elif self.name in CROWDNAV_RECORDED and self.robot == "holonomic":
            ref = CROWDNAV_RECORDED[self.name]
            row["vs_crowdnav_recorded"] = {
                "crowdnav_steps_per_s": ref,
                "env_steps_per_s_ratio": round(row["env_steps_per_s"] / ref, 1),
                "with_resets_ratio": round(row["env_steps_per_s_with_resets"] / ref, 1),
            }
        self.env.close()
        self.gym.close()
        return row


def run(quick: bool = False, rounds: int | None = None, episodes: int | None = None) -> dict:
    """Time every row (`QUICK_ROWS` when `quick`) and return the results; writes nothing."""
    rounds = rounds or (2 if quick else 5)
    load_start = os.getloadavg()[0]
    overhead = clock_overhead()
    rows = []
    for task, robot in (QUICK_ROWS if quick else ROWS):
        count = episodes or ((4 if quick else 12) if robot == "holonomic" else (2 if quick else 4))
        rows.append(Row(task, robot, count))
    for _ in range(rounds):
        for row in rows:
            row.round(overhead)
    results = [row.result() for row in rows]
    crowdnav = any("vs_crowdnav_env" in r for r in results)
    first = {} if quick else {task: first_step_seconds(task)
                              for task in ("Circle15-v1", "Circle15-v0")}
    return {
        "command": " ".join(["python benchmarks/bench_env.py", *sys.argv[1:]])
        if Path(sys.argv[0]).name == "bench_env.py" else f"bench_env.run(quick={quick})",
        "quick": quick, "rounds": rounds,
        "clock": "process CPU time", "clock_overhead_us": round(overhead * 1e6, 2),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                   f"Python {platform.python_version()}, mujoco {mujoco.__version__}",
        "load_average_1min": [round(load_start, 1), round(os.getloadavg()[0], 1)],
        "crowdnav": ("crowd_sim imported: CrowdNav's env timed in the same run" if crowdnav else
                     "crowd_sim does not import here: ratios against CrowdNav's steps per second "
                     f"recorded on this machine kind ({CROWDNAV_RECORDED}), not this run"),
        "rows": results,
        "first_env_step_s": first,
    }


def _summary(result: dict) -> str:
    lines = []
    for r in result["rows"]:
        line = (f"{r['task']:13s} {r['robot']:9s} env {r['env_step_us']:7.1f} us "
                f"({r['env_steps_per_s']:7.0f}/s, {r['env_steps_per_s_with_resets']:7.0f}/s with "
                f"resets)  navground update {r['navground_update_us']:6.1f} us -> "
                f"x{r['env_vs_navground_update']:.2f}  crowd x{r['crowd_vs_navground_update']:.2f}"
                f"  gym +{100 * r['gym_wrapper_cost']:.0f} %  vs physics+crowd "
                f"x{r['env_vs_physics_crowd']:.2f}")
        if "vs_crowdnav_env" in r:
            line += f"  CrowdNav x{r['vs_crowdnav_env']}"
        elif "vs_crowdnav_recorded" in r:
            line += f"  CrowdNav (recorded) x{r['vs_crowdnav_recorded']['with_resets_ratio']}"
        lines.append(line)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="three rows, two rounds")
    parser.add_argument("--rounds", type=int, default=None, help="timing rounds (default 5)")
    parser.add_argument("--episodes", type=int, default=None, help="episodes per row")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if args.rounds is not None and args.rounds < 1:
        parser.error("--rounds must be >= 1")
    if args.episodes is not None and args.episodes < 1:
        parser.error("--episodes must be >= 1")
    result = run(args.quick, args.rounds, args.episodes)
    print(_summary(result))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"-> {args.out}")
    return result


if __name__ == "__main__":
    main()
