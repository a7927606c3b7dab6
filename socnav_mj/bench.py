"""Environment throughput, measured against references taken in the same run.

The machines are shared and noisy, so each number comes with a reference measured right
beside it: the bare navground world update of the same crowd (the floor any crowd simulation
pays; for the CrowdNav-exact crowd of v1 tasks, which has no navground world, its preferred
velocities plus compiled ORCA solve, `crowd_world_update_us` all the same) and the bare MuJoCo substeps of the same scene. `overhead_vs_physics_crowd` is the share
of a step the task itself adds on top of those two.
"""

from __future__ import annotations

import os
import time

import numpy as np


def _single_thread() -> None:
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")


#: the clock benchmarks read: CPU time of this process, so that other jobs on this shared
#: 2-core machine (which stretch wall time while we are descheduled) do not count against us;
#: set SOCNAV_BENCH_CLOCK=wall for wall-clock time
CLOCK = time.process_time if os.environ.get("SOCNAV_BENCH_CLOCK", "cpu") == "cpu" else time.perf_counter


def time_calls(fn, calls: int) -> tuple[float, float]:
    """(wall, thread-CPU) seconds per call of `fn` over `calls` calls (the latency benchmarks)."""
    w0, c0 = time.perf_counter(), time.thread_time()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - w0) / calls, (time.thread_time() - c0) / calls


def _time_loop(fn, n: int, repeats: int = 3) -> float:
    """Best-of-`repeats` seconds per call of `fn` over `n` calls."""
    best = float("inf")
    for _ in range(repeats):
        t0 = CLOCK()
        for _ in range(n):
            fn()
        best = min(best, (CLOCK() - t0) / n)
    return best


def _instrument(env) -> dict:
    """Wrap the env's physics call, crowd step and step to accumulate their CPU time."""
    import socnav_mj.gym as gym_module

    acc = {"physics": 0.0, "crowd": 0.0, "total": 0.0, "steps": 0}
    real_mujoco = gym_module.mujoco

    class _TimedMujoco:
        def __getattr__(self, name):
            return getattr(real_mujoco, name)

        @staticmethod
        def mj_step(*args):
            t0 = CLOCK()
            real_mujoco.mj_step(*args)
            acc["physics"] += CLOCK() - t0

    gym_module.mujoco = _TimedMujoco()
    crowd_step, env_step = env.task.crowd.step, env.step

    def timed_crowd(*args, **kwargs):
        t0 = CLOCK()
        crowd_step(*args, **kwargs)
        acc["crowd"] += CLOCK() - t0

    def timed_step(action):
        t0 = CLOCK()
        out = env_step(action)
        acc["total"] += CLOCK() - t0
        acc["steps"] += 1
        return out

    env.task.crowd.step = timed_crowd
    env.step = timed_step
    def restore():
        gym_module.mujoco = real_mujoco
        del env.task.crowd.step, env.step  # back to the class methods

    acc["restore"] = restore
    return acc


def bench_env(task: str, robot: str | None = None, steps: int = 5000, dynamics: str | None = None,
              seed: int = 0, rounds: int = 5) -> dict:
    """Steps per second of the gymnasium env under uniform random actions (resets included).

    The env step, the crowd step alone and the bare MuJoCo substeps are timed in interleaved
    rounds and each takes its best round, so a burst of load on this shared machine hits all
    three alike instead of skewing the ratios.
    """
    _single_thread()
    import mujoco

    from socnav_mj.gym import SocNavEnv
    from socnav_mj.suite.socnav import n_substeps

    overrides = {k: v for k, v in dict(robot=robot, dynamics=dynamics).items() if v is not None}
    env = SocNavEnv(task=task, **overrides)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(4096, 2)).astype(np.float32)
    state = {"i": 0, "episodes": 0}
    env.reset(seed=seed)

    def env_step():
        i = state["i"] = (state["i"] + 1) % len(actions)
        _, _, term, trunc, _ = env.step(actions[i])
        if term or trunc:
            env.reset()
            state["episodes"] += 1

    crowd = env.task.crowd
    dt = env.config.control_dt
    nsub = n_substeps(env.physics, dt)
    m, d = env.physics.model.ptr, env.physics.data.ptr
    if crowd._world is not None:  # navground's crowds: its C++ world update alone
        def crowd_core():
            crowd._world.update(dt)
    else:  # the CrowdNav-exact crowd (v1): its compiled ORCA solve alone
        from socnav_mj.crowd.orca import preferred_velocities

        def crowd_core():
            pref = preferred_velocities(crowd.positions, crowd.goals)
            crowd._orca.step(crowd.positions, crowd.velocities, pref, dt)
    per = max(steps // rounds, 1)
    best = {"env": np.inf, "world": np.inf, "crowd": np.inf, "physics": np.inf, "reset": np.inf}
    for _ in range(rounds):
        best["env"] = min(best["env"], _time_loop(env_step, per, repeats=1))
        best["world"] = min(best["world"], _time_loop(crowd_core, per, repeats=1))
        best["crowd"] = min(best["crowd"], _time_loop(lambda: crowd.step(dt), per, repeats=1))
        # the bare substeps of a driving robot (wheels spinning, rollers in contact), as in a step
        env.task.robot.apply_command(env.physics, np.array([0.6, 0.3]))
        best["physics"] = min(best["physics"],
                              _time_loop(lambda: mujoco.mj_step(m, d, nsub), max(per // 5, 20), repeats=1))
        best["reset"] = min(best["reset"], _time_loop(env.reset, 20, repeats=1))
        env.reset()
    inside = _instrument(env)  # a separate, instrumented pass (the wrappers cost a little)
    _time_loop(env_step, per, repeats=1)
    inside["restore"]()
    env.close()
    per_step = best["env"]
    # Inside the env's own steps: the share spent in MuJoCo and in the crowd, with the same
    # actions and states as the step itself (a separate bare loop cannot reproduce those).
    inside_physics = inside["physics"] / max(inside["steps"], 1)
    inside_crowd = inside["crowd"] / max(inside["steps"], 1)
    inside_total = inside["total"] / max(inside["steps"], 1)
    return {
        "task": task,
        "robot": env.config.robot,
        "dynamics": dynamics,
        "pedestrians": env.config.num_pedestrians,
        "env_steps_per_s": 1.0 / per_step,
        "step_us": per_step * 1e6,
        "crowd_world_update_us": best["world"] * 1e6,
        "crowd_step_us": best["crowd"] * 1e6,
        "physics_substeps_us": best["physics"] * 1e6,
        "substeps": nsub,
        "reset_us": best["reset"] * 1e6,
        "overhead_vs_physics_crowd": per_step / (best["crowd"] + best["physics"]) - 1.0,
        "in_step_physics_us": inside_physics * 1e6,
        "in_step_crowd_us": inside_crowd * 1e6,
        "task_overhead_in_step": inside_total / (inside_physics + inside_crowd) - 1.0,
        "episodes": state["episodes"],
        "load_average_1min": os.getloadavg()[0],
        "clock": "process CPU time" if CLOCK is time.process_time else "wall",
    }
