"""Physics cost of the wheel-level mecanum rover while driving.

Reports microseconds per `mj_step` and env-equivalent control steps per second (one control
step = 0.25 s of simulated time = 0.25 / timestep substeps), for the bare rover scene built the
way the task builds it, while the rover follows a changing (vx, vy) command. Pedestrians,
crowd model, rewards and rendering are not included: this is the floor under an env step.

    python benchmarks/bench_mecanum.py [--seconds 20] [--repeats 3] [--profile nominal]

Writes benchmarks/results/mecanum_physics.json.

    python benchmarks/bench_mecanum.py --compare-solver [--episodes 15] [--repeats 3]

compares MuJoCo's PGS solver (dynamics profile `fast_solver`) with the scenes' Newton on the same
rover: cost per mj_step (bare scene, interleaved repeats) and per env step; velocity tracking on
the model card's commands; and trajectories over `--episodes` episodes of the shipped base
policy on Corridor5KeepRight-v0 (closed loop, each solver its own episode, same seeds and noise)
and of the Newton episodes' actions replayed under PGS (open loop: the solver's effect alone),
and each Newton step retaken by PGS from the same state (the difference a single step makes).
Writes benchmarks/results/mecanum_solver.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "disable")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from dm_control.mujoco import Physics, wrapper  # noqa: E402

from socnav_mj.robots import make_robot  # noqa: E402

CONTROL_DT = 0.25
RESULTS = Path(__file__).resolve().parent / "results" / "mecanum_physics.json"
SOLVER_RESULTS = RESULTS.with_name("mecanum_solver.json")
#: the dynamics profile that switches the scene to PGS
FAST_SOLVER = "fast_solver"
#: the model card's tracking commands: (vx, vy) [m/s] and an optional yaw-rate command [rad/s]
TRACKING_CASES = {
    "vx 0.6": ((0.6, 0.0), None), "vy 0.5": ((0.0, 0.5), None),
    "(0.4, -0.4)": ((0.4, -0.4), None), "(-0.3, 0.4)": ((-0.3, 0.4), None),
    "wz 0.8": ((0.0, 0.0), 0.8), "vx 1.0": ((1.0, 0.0), None), "vy 1.0": ((0.0, 1.0), None),
    "(0.7, 0.7)": ((0.7, 0.7), None),
}


def build(profile: str):
    """Robot and physics, compiled as the task does."""
    robot = make_robot("mecanum", profile)
    spec = mujoco.MjSpec.from_file(str(robot.scene_path))
    robot.configure_spec(spec)
    physics = Physics.from_model(wrapper.MjModel(spec.compile()))
    robot.bind(physics)
    return robot, physics


def run(robot, physics, sim_seconds: float, seed: int, clock=time.perf_counter) -> dict:
    """Drive for `sim_seconds` with a new random command every control step; time the steps
    with `clock` (wall time by default; the solver comparison reads process CPU time)."""
    rng = np.random.default_rng(seed)
    n_sub = int(round(CONTROL_DT / physics.model.opt.timestep))
    n_control = int(round(sim_seconds / CONTROL_DT))
    with physics.reset_context():
        robot.reset(physics, np.zeros(2), 0.0)
    commands = rng.uniform(-0.7, 0.7, size=(n_control, 2))
    ncon = []
    start = clock()
    for command in commands:
        robot.apply_command(physics, command)
        physics.step(n_sub)
        ncon.append(physics.data.ncon)
    elapsed = clock() - start
    return {
        "seconds": elapsed,
        "us_per_mj_step": elapsed / (n_control * n_sub) * 1e6,
        "control_steps_per_s": n_control / elapsed,
        "realtime_factor": sim_seconds / elapsed,
        "mean_contacts": float(np.mean(ncon)),
        "warnings": int(sum(w.number for w in physics.data.warning)),
    }


def raw_mj_step(physics, steps: int) -> float:
    """µs per bare mujoco.mj_step (no dm_control wrapper), wheels at a fixed command."""
    model, data = physics.model.ptr, physics.data.ptr
    start = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return (time.perf_counter() - start) / steps * 1e6


def tracking(robot, physics, command, yaw_rate: float | None, duration: float = 4.0,
             settle: float = 1.0) -> dict:
    """Achieved chassis-frame (vx, vy) and wz from the displacement over `duration - settle` s
    after `settle` s of a constant command, one command per control step (as the model card)."""
    with physics.reset_context():
        robot.reset(physics, np.array([0.0, -4.0]), math.pi / 2)
    n_sub = int(round(CONTROL_DT / physics.model.opt.timestep))
    start = None
    for k in range(int(round(duration / CONTROL_DT))):
        if start is None and k * CONTROL_DT >= settle - 1e-9:
            start = robot.state(physics)
        robot.apply_command(physics, np.asarray(command, dtype=float), yaw_rate=yaw_rate)
        physics.step(n_sub)
    end = robot.state(physics)
    elapsed = duration - settle
    moved = end.position - start.position
    c, s = math.cos(math.pi / 2), math.sin(math.pi / 2)
    body = np.array([c * moved[0] + s * moved[1], -s * moved[0] + c * moved[1]]) / elapsed
    wz = (end.yaw - start.yaw) / elapsed
    if yaw_rate is None:
        error = float(np.linalg.norm(body - command) / np.linalg.norm(command))
    else:
        error = abs(wz - yaw_rate) / yaw_rate
    return {"achieved": [round(float(v), 4) for v in body], "wz": round(float(wz), 4),
            "error_pct": round(100 * error, 2)}


def _episode(env, policy, seed: int, actions: list[np.ndarray] | None = None,
             shadow=None) -> dict:
    """One episode of `policy` (closed loop) or of `actions` (open loop), with its trajectory,
    actions, outcome, the rollout's tracking error and the CPU time of the env steps alone.

    With `shadow` (the other solver's env), every control step is also taken by the shadow's
    physics from this episode's state with the same controls: `step_deviation` is how far the
    robot ends up apart after one step from the same state (the local difference)."""
    local = []
    if shadow is not None:
        state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        m, d = env.physics.model.ptr, env.physics.data.ptr
        sm, sd = shadow.physics.model.ptr, shadow.physics.data.ptr
        buffer = np.empty(mujoco.mj_stateSize(m, state_spec))
        robot = env.task.robot
        n_sub = env._n_substeps
    obs, _ = env.reset(seed=seed)
    if actions is None:
        policy.reset()
        policy.seed_episode(seed)
    task = env.task
    path, taken, track, step_s = [task.robot_state.position.copy()], [], [], 0.0
    info: dict = {}
    for t in range(env.config.max_steps):
        if actions is not None and t >= len(actions):
            break
        action = policy.act(obs) if actions is None else actions[t]
        start, yaw = task.robot_state.position.copy(), task.robot_state.yaw
        if shadow is not None:
            mujoco.mj_getState(m, d, buffer, state_spec)
        t0 = time.process_time()
        obs, _, terminated, truncated, info = env.step(action)
        step_s += time.process_time() - t0
        if shadow is not None:
            mujoco.mj_setState(sm, sd, buffer, state_spec)
            sd.ctrl[:] = d.ctrl
            mujoco.mj_step(sm, sd, n_sub)
            qx, qy = robot._qx, robot._qy
            local.append(float(np.hypot(sd.qpos[qx] - d.qpos[qx], sd.qpos[qy] - d.qpos[qy])))
        vx, vy = (task.robot_state.position - start) / CONTROL_DT
        c, s = math.cos(yaw), math.sin(yaw)
        track.append(float(np.linalg.norm(task.command - (c * vx + s * vy, -s * vx + c * vy))))
        path.append(task.robot_state.position.copy())
        taken.append(np.asarray(action, dtype=np.float32).copy())
        if terminated or truncated:
            break
    outcome = ("success" if info.get("is_success") else "collision" if info.get("collision")
               else "timeout" if info.get("timeout") else "cut")
    return {"path": np.array(path), "actions": taken, "outcome": outcome, "steps": len(taken),
            "tracking_error": float(np.mean(track)), "step_s": step_s,
            "step_deviation": max(local) if local else None}


def _deviation(a: np.ndarray, b: np.ndarray) -> tuple[float, int | None]:
    """(max distance between two paths over their common steps, first step beyond 1 cm)."""
    n = min(len(a), len(b))
    d = np.linalg.norm(a[:n] - b[:n], axis=1)
    beyond = np.flatnonzero(d > 0.01)
    return float(d.max()), (int(beyond[0]) if len(beyond) else None)


def compare_solvers(episodes: int, repeats: int, seconds: float,
                    task: str = "Corridor5KeepRight-v0") -> dict:
    """Newton (the scenes' solver) against PGS (`fast_solver`) on the rover; see the docstring."""
    import warnings

    from socnav_mj.eval.rollout import episode_seeded
    from socnav_mj.gym import SocNavEnv
    from socnav_mj.policies.base import load_base_policy

    profiles = {"Newton": "nominal", "PGS": FAST_SOLVER}
    built = {name: build(profile) for name, profile in profiles.items()}
    for robot, physics in built.values():
        run(robot, physics, 2.0, seed=123)  # warm-up
    speed: dict[str, list[float]] = {name: [] for name in profiles}
    for i in range(repeats):  # interleaved: load hits both alike
        for name, (robot, physics) in built.items():
            speed[name].append(run(robot, physics, seconds, seed=i,
                                   clock=time.process_time)["us_per_mj_step"])
    best = {name: min(values) for name, values in speed.items()}
    track = {name: {case: tracking(*built[name], command, yaw_rate)
                    for case, (command, yaw_rate) in TRACKING_CASES.items()}
             for name in profiles}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium: v0 is out of date
        envs = {name: SocNavEnv(task, robot="mecanum", dynamics=profile)
                for name, profile in profiles.items()}
    import torch

    torch.set_num_threads(1)  # idle intra-op threads would count in the env steps' CPU time
    policy = episode_seeded(load_base_policy())
    rows, step_s, steps = [], dict.fromkeys(profiles, 0.0), dict.fromkeys(profiles, 0)
    for seed in range(1000, 1000 + episodes):
        closed = {name: _episode(env, policy, seed) for name, env in envs.items()}
        replay = _episode(envs["PGS"], None, seed, actions=closed["Newton"]["actions"])
        local = _episode(envs["Newton"], None, seed, actions=closed["Newton"]["actions"],
                         shadow=envs["PGS"])["step_deviation"]
        for name, ep in closed.items():
            step_s[name] += ep["step_s"]
            steps[name] += ep["steps"]
        closed_dev, closed_first = _deviation(closed["Newton"]["path"], closed["PGS"]["path"])
        open_dev, open_first = _deviation(closed["Newton"]["path"], replay["path"])
        rows.append({
            "seed": seed,
            "outcome": {name: ep["outcome"] for name, ep in closed.items()},
            "steps": {name: ep["steps"] for name, ep in closed.items()},
            "tracking_error": {name: round(ep["tracking_error"], 5) for name, ep in closed.items()},
            "closed_loop_max_deviation_m": round(closed_dev, 5),
            "closed_loop_first_step_beyond_1cm": closed_first,
            "open_loop_max_deviation_m": round(open_dev, 6),
            "open_loop_first_step_beyond_1cm": open_first,
            "one_step_max_deviation_m": round(local, 7),
        })
    for env in envs.values():
        env.close()

    def summary(key: str) -> dict:
        values = np.array([r[key] for r in rows])
        return {"median": round(float(np.median(values)), 5), "max": round(float(values.max()), 5)}

    return {
        "command": " ".join(["python benchmarks/bench_mecanum.py", *sys.argv[1:]]),
        "task": task, "episodes": episodes, "policy": "shipped base policy (noise seeded per case)",
        "mujoco": mujoco.__version__, "machine": platform.machine(), "cpu_count": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 1),
        "us_per_mj_step": {name: round(v, 2) for name, v in best.items()},
        "all_us_per_mj_step": {name: [round(v, 2) for v in vs] for name, vs in speed.items()},
        "pgs_speedup_mj_step": round(best["Newton"] / best["PGS"], 3),
        "env_step_ms": {name: round(step_s[name] / max(steps[name], 1) * 1e3, 3)
                        for name in profiles},
        "pgs_speedup_env_step": round((step_s["Newton"] / steps["Newton"])
                                      / (step_s["PGS"] / steps["PGS"]), 3),
        "tracking": track,
        "tracking_error_episodes_mean": {
            name: round(float(np.mean([r["tracking_error"][name] for r in rows])), 5)
            for name in profiles},
        "same_outcome": sum(r["outcome"]["Newton"] == r["outcome"]["PGS"] for r in rows),
        "closed_loop_max_deviation_m": summary("closed_loop_max_deviation_m"),
        "open_loop_max_deviation_m": summary("open_loop_max_deviation_m"),
        "one_step_max_deviation_m": summary("one_step_max_deviation_m"),
        "episodes_detail": rows,
        "clock": "process CPU time",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per repeat")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many repeats")
    parser.add_argument("--profile", default="nominal", help="dynamics profile spec")
    parser.add_argument("--compare-solver", action="store_true",
                        help="Newton vs PGS (fast_solver): cost, tracking, trajectories")
    parser.add_argument("--episodes", type=int, default=15, help="episodes for --compare-solver")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    if args.compare_solver:
        result = compare_solvers(args.episodes, args.repeats, args.seconds)
        out = args.out or SOLVER_RESULTS
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=1) + "\n")
        print(f"PGS vs Newton: mj_step x{result['pgs_speedup_mj_step']} faster, env step "
              f"x{result['pgs_speedup_env_step']}; same outcome in {result['same_outcome']}/"
              f"{result['episodes']} episodes; open-loop deviation median "
              f"{result['open_loop_max_deviation_m']['median'] * 1e3:.2f} mm, max "
              f"{result['open_loop_max_deviation_m']['max'] * 1e3:.2f} mm; one step from the same "
              f"state max {result['one_step_max_deviation_m']['max'] * 1e3:.3f} mm; closed-loop max "
              f"{result['closed_loop_max_deviation_m']['max'] * 1e3:.1f} mm -> {out}")
        return
    args.out = args.out or RESULTS

    robot, physics = build(args.profile)
    run(robot, physics, 2.0, seed=123)  # warm-up
    runs = [run(robot, physics, args.seconds, seed=i) for i in range(args.repeats)]
    best = min(runs, key=lambda r: r["seconds"])
    model = physics.model
    result = {
        "robot": "mecanum",
        "profile": args.profile,
        "timestep": model.opt.timestep,
        "substeps_per_control_step": int(round(CONTROL_DT / model.opt.timestep)),
        "control_dt": CONTROL_DT,
        "nv": int(model.nv),
        "ngeom": int(model.ngeom),
        "sim_seconds_per_repeat": args.seconds,
        "repeats": args.repeats,
        "best": best,
        "all_us_per_mj_step": [round(r["us_per_mj_step"], 2) for r in runs],
        "raw_mj_step_us": raw_mj_step(physics, 4000),
        "mujoco": mujoco.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],  # the box may be shared: read timings with it
        "note": "bare rover scene, no pedestrians/crowd/rendering; best of repeats",
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(
        f"mecanum ({args.profile}): {best['us_per_mj_step']:.1f} us/mj_step, "
        f"{best['control_steps_per_s']:.0f} control steps/s "
        f"({best['realtime_factor']:.0f}x real time), raw mj_step {result['raw_mj_step_us']:.1f} us, "
        f"{best['mean_contacts']:.1f} contacts -> {args.out}"
    )


if __name__ == "__main__":
    main()
