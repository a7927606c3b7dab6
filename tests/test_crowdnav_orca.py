"""`socnav_mj.crowd.orca` against crowds recorded with CrowdNav (crowd_sim + python-rvo2).

Every case of both recordings in tests/data is replayed from its humans' starts and goals for
the recorded 60 steps (15 s). RVO2 computes in float32 and this module in float64, so a few
crowded cases drift apart after the first near-tie; the bulk must stay on CrowdNav's paths and
the crowd statistics must match. The unit tests pin the RVO2 semantics that navground's ORCA
lacks: the max-speed disc (not the preferred speed) bounds the solve, and a resting agent still
dodges.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from socnav_mj.crowd.orca import (
    OrcaCrowd,
    _least_violations,
    _linear_program2,
    _linear_program3,
    crowd_statistics,
    deviation_statistics,
    preferred_velocities,
    reference_linear_program,
)

DATA = Path(__file__).resolve().parent / "data"
RECORDINGS = {
    "circle15": "crowdnav_circle15_cases200-249.npz",
    "square30": "crowdnav_square30_cases200-249.npz",
}


@pytest.fixture(scope="module", params=sorted(RECORDINGS))
def replay(request):
    """(name, recording, CrowdNav's positions, ours) for one recording, all cases."""
    rec = np.load(DATA / RECORDINGS[request.param])
    dt = float(rec["dt"])
    steps = rec["humans"].shape[1] - 1
    orca = OrcaCrowd(radius=float(rec["radius"]), v_pref=float(rec["v_pref"]))
    ours = np.stack([orca.simulate(s, g, steps, dt) for s, g in zip(rec["starts"], rec["goals"],
                                                                    strict=True)])
    return request.param, rec, rec["humans"].astype(np.float64), ours


def test_recordings_are_what_the_readme_says(replay):
    name, rec, crowdnav, _ = replay
    stats = crowd_statistics(crowdnav, rec["goals"], float(rec["dt"]))
    expected = {"circle15": (0.0069, 0.925), "square30": (0.0475, 0.846)}[name]
    assert stats["close_pair_share"] == pytest.approx(expected[0], abs=5e-4)
    assert stats["goal_reach"] == pytest.approx(expected[1], abs=5e-4)
    np.testing.assert_allclose(crowdnav[:, 0], rec["starts"], atol=1e-6)


def test_paths_follow_crowdnav(replay):
    _, _, crowdnav, ours = replay
    dev = deviation_statistics(ours, crowdnav)
    assert dev["median"] <= 0.005, dev
    assert dev["mean"] <= 0.10, dev


def test_crowd_statistics_match_crowdnav(replay):
    _, rec, crowdnav, ours = replay
    dt = float(rec["dt"])
    theirs, mine = crowd_statistics(crowdnav, rec["goals"], dt), crowd_statistics(ours, rec["goals"], dt)
    ratio = mine["close_pair_share"] / theirs["close_pair_share"]
    assert 1 / 1.5 <= ratio <= 1.5, (mine, theirs)
    assert abs(mine["goal_reach"] - theirs["goal_reach"]) <= 0.02, (mine, theirs)
    assert mine["min_distance"] >= 0.5, mine
    assert mine["mean_speed"] == pytest.approx(theirs["mean_speed"], rel=0.02)


# -- RVO2 semantics ------------------------------------------------------------------------------
def test_resting_agent_dodges_an_oncoming_one():
    orca = OrcaCrowd()
    v = orca.step([[0.0, 0.0], [2.0, 0.0]], [[0.0, 0.0], [-1.0, 0.0]],
                  [[0.0, 0.0], [-1.0, 0.0]], 0.25)
    assert np.linalg.norm(v[0]) > 0.05  # navground's ORCA caps it at its preferred speed, 0
    # and over time the two never touch
    p, vel = np.array([[0.0, 0.0], [3.0, 0.0]]), np.array([[0.0, 0.0], [-1.0, 0.0]])
    goals = np.array([[0.0, 0.0], [-3.0, 0.0]])
    closest = np.inf
    for _ in range(30):
        vel = orca.step(p, vel, preferred_velocities(p, goals), 0.25)
        p = p + vel * 0.25
        closest = min(closest, float(np.linalg.norm(p[0] - p[1])))
    assert closest > 0.6


@pytest.mark.parametrize("other, other_velocity", [
    ([0.2, -1.2], [0.0, 1.0]),   # crossing from the right: speed up to pass in front
    ([-1.0, 0.0], [1.0, 0.0]),   # overtaken from behind at 1 m/s
])
def test_speed_may_exceed_the_preferred_speed_up_to_max_speed(other, other_velocity):
    orca = OrcaCrowd(v_pref=1.0)
    v = orca.step([[0.0, 0.0], other], [[0.3, 0.0], other_velocity],
                  [[0.3, 0.0], other_velocity], 0.25)
    speed = np.linalg.norm(v[0])
    assert 0.35 < speed <= 1.0 + 1e-12


def test_max_speed_bounds_every_velocity():
    rng = np.random.default_rng(3)
    orca = OrcaCrowd(v_pref=0.7)
    p = rng.uniform(-2, 2, (25, 2))
    v = orca.step(p, rng.uniform(-1, 1, (25, 2)), rng.uniform(-2, 2, (25, 2)), 0.25)
    assert np.all(np.linalg.norm(v, axis=1) <= 0.7 + 1e-9)


def test_agent_at_its_goal_gets_a_finite_small_velocity():
    pref = preferred_velocities([[1.0, 1.0], [3.0, 1.0]], [[1.0, 1.0], [1.0, 1.0]])
    np.testing.assert_array_equal(pref[0], [0.0, 0.0])  # not a huge vector towards itself
    np.testing.assert_allclose(pref[1], [-1.0, 0.0])  # unit beyond 1 m
    np.testing.assert_allclose(preferred_velocities([[0.5, 0.0]], [[0.0, 0.0]]), [[-0.5, 0.0]])
    orca = OrcaCrowd()
    v = orca.step([[1.0, 1.0], [3.0, 1.0]], [[0.0, 0.0], [-1.0, 0.0]], pref, 0.25)
    assert np.all(np.isfinite(v)) and np.all(np.linalg.norm(v, axis=1) <= 1.0 + 1e-12)
    # coincident agents at rest (RVO2 would divide by zero) still give finite velocities
    v = orca.step([[0.0, 0.0], [0.0, 0.0]], np.zeros((2, 2)), np.zeros((2, 2)), 0.25)
    assert np.all(np.isfinite(v))


def test_small_crowds_and_a_lone_agent():
    orca = OrcaCrowd()
    np.testing.assert_allclose(orca.step([[0.0, 0.0]], [[0.0, 0.0]], [[2.0, 0.0]], 0.25),
                               [[1.0, 0.0]])  # the preferred velocity, clipped to max speed
    far = orca.step([[0.0, 0.0], [20.0, 0.0]], np.zeros((2, 2)), [[1.0, 0.0], [-1.0, 0.0]], 0.25)
    np.testing.assert_allclose(far, [[1.0, 0.0], [-1.0, 0.0]])  # beyond neighbor_dist


def test_a_sensed_extra_agent_is_avoided():
    orca = OrcaCrowd()
    alone = orca.step([[0.0, 0.0]], [[1.0, 0.0]], [[1.0, 0.0]], 0.25)
    robot = orca.step([[0.0, 0.0]], [[1.0, 0.0]], [[1.0, 0.0]], 0.25,
                      extra_positions=[[1.5, 0.0]], extra_velocities=[[-1.0, 0.0]],
                      extra_radii=0.3)
    assert robot.shape == (1, 2) and abs(robot[0, 1]) > 0.05 and not np.allclose(robot, alone)


def _random_lines(rng, agents, k, spread):
    d = np.exp(1j * rng.uniform(0, 2 * np.pi, (k, agents)))
    q = rng.normal(0, spread, (k, agents)) + 1j * rng.normal(0, spread, (k, agents))
    present = rng.random((k, agents)) < 0.8
    return np.where(present, d, 1.0), np.where(present, q, -1e6j), present


@pytest.mark.parametrize("spread", [0.25, 0.6])
def test_vectorised_programs_equal_rvo2s_incremental_ones(spread):
    """The enumerated solves give RVO2's linearProgram2 / linearProgram3 velocities."""
    rng = np.random.default_rng(7)
    d, q, present = _random_lines(rng, 600, 10, spread)
    pref = rng.normal(0, 0.8, 600) + 1j * rng.normal(0, 0.8, 600)
    with np.errstate(all="ignore"):
        v, infeasible = _linear_program2(d, q, pref, 1.0)
        vertices = _linear_program3(d[:, infeasible], q[:, infeasible], 1.0)
        # the per-agent float solver, as used for a few infeasible agents at a time
        one_by_one = np.concatenate([
            _least_violations(d[:, rows], q[:, rows], pref[rows], 1.0)
            for rows in np.array_split(infeasible, len(infeasible))])
    assert 0 < len(infeasible) < 600
    np.testing.assert_allclose(one_by_one, vertices, atol=1e-7)
    v[infeasible] = vertices
    for a in range(600):
        lines = [(d[j, a].real, d[j, a].imag, q[j, a].real, q[j, a].imag)
                 for j in range(10) if present[j, a]]
        ref = reference_linear_program(lines, 1.0, (pref[a].real, pref[a].imag))
        assert abs(complex(*ref) - v[a]) < 1e-7, a


@pytest.mark.parametrize(("kind", "n", "visible"), [("circle", 15, False), ("square", 30, True),
                                                    ("circle", 5, True)])
def test_compiled_step_equals_the_numpy_reference(kind, n, visible):
    """The numba kernel (RVO2's incremental programs) and the vectorised numpy solver agree to
    1e-9 m/s on whole episodes, infeasible (linearProgram3) agents included."""
    from socnav_mj.crowd.scenarios import generate

    fast, slow = OrcaCrowd(), OrcaCrowd(backend="numpy")
    worst, infeasible = 0.0, 0
    for seed in range(6):
        sc = generate(kind, np.random.RandomState(seed), n)
        p, v = sc.ped_starts.copy(), np.zeros((n, 2))
        for t in range(60):
            pref = preferred_velocities(p, sc.ped_goals)
            extra = ((np.array([[0.0, -4.0 + 0.1 * t]]), np.array([[0.0, 0.4]]), 0.3) if visible
                     else (None, None, None))
            a, b = fast.step(p, v, pref, 0.25, *extra), slow.step(p, v, pref, 0.25, *extra)
            worst = max(worst, float(np.abs(a - b).max()))
            np.testing.assert_array_equal(np.sort(fast.last_infeasible),
                                          np.sort(slow.last_infeasible))
            infeasible += len(slow.last_infeasible)
            v = b
            p = p + v * 0.25
    assert worst <= 1e-9
    assert infeasible > 0  # linearProgram3 was exercised


def test_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="unknown OrcaCrowd backend"):
        OrcaCrowd(backend="cuda").step(np.zeros((2, 2)) + [[0, 0], [1, 0]], np.zeros((2, 2)),
                                       np.zeros((2, 2)), 0.25)


@pytest.mark.parametrize(("kind", "n", "visible"), [("circle", 15, False), ("square", 30, True),
                                                    ("corridor", 5, False)])
def test_advance_equals_the_numpy_steps_bit_for_bit(kind, n, visible):
    """`advance` (one compiled call) moves a crowd exactly as preferred_velocities, the
    compiled step and p + v dt in numpy do, bit for bit over whole episodes, goals reached
    (preferred speed below 1) and a visible robot included."""
    from socnav_mj.crowd.scenarios import generate

    crowd = OrcaCrowd()
    reached = 0
    for seed in range(4):
        sc = generate(kind, np.random.RandomState(seed), n)
        p, v = sc.ped_starts.copy(), np.zeros((n, 2))
        fp, fv = p.copy(), v.copy()
        for t in range(60):
            robot = np.array([0.1, -4.0 + 0.1 * t, 0.0, 0.4])
            extra = (robot[None, :2], robot[None, 2:], 0.3) if visible else (None, None, None)
            v = crowd.step(p, v, preferred_velocities(p, sc.ped_goals), 0.25, *extra)
            rows = crowd.last_infeasible.copy()
            p = p + v * 0.25
            fp, fv = crowd.advance(fp, fv, sc.ped_goals, 0.25, robot if visible else None, 0.3)
            np.testing.assert_array_equal(fp.view(np.int64), p.view(np.int64))
            np.testing.assert_array_equal(fv.view(np.int64), v.view(np.int64))
            np.testing.assert_array_equal(crowd.last_infeasible, rows)
        reached += int((np.linalg.norm(p - sc.ped_goals, axis=1) < 1.0).sum())
    assert reached > 0


def test_numpy_cabs_is_numpys_complex_absolute_bit_for_bit():
    """The kernel's |x + iy| rounds as numpy's (its SIMD loop is not libm's hypot, which
    differs in the last bit for a third of these inputs)."""
    from numba import njit

    from socnav_mj.crowd._orca_jit import numpy_cabs

    @njit
    def many(x, y):
        out = np.empty_like(x)
        for i in range(len(x)):
            out[i] = numpy_cabs(x[i], y[i])
        return out

    rng = np.random.default_rng(0)
    x, y = rng.normal(0, 3, 200_000), rng.normal(0, 3, 200_000)
    x[::10], y[5::17], x[3::23] = 0.0, 0.0, y[3::23]
    want = np.abs(x + 1j * y)
    np.testing.assert_array_equal(many(x, y).view(np.int64), want.view(np.int64))
    assert (np.hypot(x, y) != want).mean() > 0.1  # so the test can tell the two apart
