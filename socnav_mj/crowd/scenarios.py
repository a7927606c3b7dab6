"""Scenario generators: where the robot and the pedestrians start and where they go.

The robot always starts at (0, -4) and goes to (0, +4) (8 m, as in CrowdNav and the paper), so
"lateral" is the world x axis and, seen from above, left is -x and right is +x.

- `circle_crossing`: CrowdNav's generator (radius 4 m, +-0.5 m uniform noise on each coordinate,
  antipodal goals, a start is rejected within 0.8 m = 2 radii + discomfort distance of any earlier
  agent's position or goal; the robot counts).
- `square_crossing`: CrowdNav's (10 m square; start on a random side's half, goal in the opposite
  half; a start is rejected within 0.8 m of any position, a goal within 0.8 m of any goal).
- `corridor`: our definition (the paper gives words only): pedestrians walk along the centre line
  (|x| <= 0.25 m) in both directions, alternating +y / -y, starting spread over the corridor
  y in [-7, 7]. When one reaches its end it re-enters at its start end (see `CorridorFlow`), so
  the two-way flow lasts the whole episode and the robot can pass on either side.

The spacing rules use the task's robot and pedestrian radii and its discomfort distance
(`min_spacing`; the 0.8 m above is CrowdNav's 0.3 + 0.3 + 0.2).

Unlike CrowdNav, whose generator loops forever on an infeasible request (30 humans on a 4 m
circle), every rejection loop is bounded and raises `InfeasibleScenarioError`.

Circle and square take a `layout`: "batched" (the default, the v0 tasks' layouts) draws candidates
in batches and discards the unused rest, so it matches CrowdNav in distribution only;
"crowdnav" consumes exactly CrowdNav's draws, one candidate at a time in CrowdNav's order, so
`RandomState(1000 + k)` gives CrowdNav's test case k (starts and goals; see docs/crowd.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

ROBOT_START = np.array([0.0, -4.0])
ROBOT_GOAL = np.array([0.0, 4.0])
ROBOT_YAW = np.pi / 2  # facing the goal: the robot frame's +x points along world +y at reset

#: rejection attempts per pedestrian before the layout is abandoned and drawn again
MAX_ATTEMPTS = 2048
#: fresh layouts tried before a request is declared infeasible. Circle15 is close to the edge of
#: CrowdNav's rule (15 starts and 15 antipodal goals 0.8 m apart on a 25 m circle): about one
#: layout in a few hundred paints itself into a corner, where CrowdNav would loop forever.
MAX_RESTARTS = 20


class InfeasibleScenarioError(ValueError):
    """A scenario request that cannot be met (too many pedestrians for the space)."""


@dataclass
class Scenario:
    """One episode's initial layout."""

    kind: str
    ped_starts: np.ndarray  # (N, 2)
    ped_goals: np.ndarray  # (N, 2)
    robot_start: np.ndarray = field(default_factory=lambda: ROBOT_START.copy())
    robot_goal: np.ndarray = field(default_factory=lambda: ROBOT_GOAL.copy())
    robot_yaw: float = ROBOT_YAW

    @property
    def num_pedestrians(self) -> int:
        return len(self.ped_starts)


def min_spacing(ped_radius: float, robot_radius: float, discomfort_dist: float) -> float:
    """CrowdNav's rejection distance: a pedestrian's radius, the larger radius of the other agent
    (the robot's for the robot) and the discomfort distance (0.8 m at the default radii)."""
    return ped_radius + max(ped_radius, robot_radius) + discomfort_dist


def _infeasible(kind: str, n: int, i: int, detail: str) -> InfeasibleScenarioError:
    return InfeasibleScenarioError(
        f"{kind} scenario with {n} pedestrians is infeasible: pedestrian {i} could not be placed "
        f"after {MAX_ATTEMPTS} attempts ({detail}) in any of {MAX_RESTARTS} fresh layouts; use "
        "fewer pedestrians or more space"
    )


#: candidates per rejection round: the first round draws FIRST_BATCH, each later round twice as
#: many (capped), so easy placements stay cheap and crowded ones take few rounds. A round's draws
#: are taken in order and the first that fits wins.
FIRST_BATCH = 8
MAX_BATCH = 256


def _batches():
    """Round sizes whose total is MAX_ATTEMPTS."""
    drawn, size = 0, FIRST_BATCH
    while drawn < MAX_ATTEMPTS:
        size = min(size, MAX_ATTEMPTS - drawn)
        yield size
        drawn += size
        size = min(2 * size, MAX_BATCH)


#: the `layout` values of circle and square crossing
LAYOUTS = ("batched", "crowdnav")
#: candidates tried per pedestrian under layout "crowdnav" before giving up (CrowdNav itself never
#: gives up). Its 500 test cases of Circle15 need at most ~1100 for any pedestrian; the cap only
#: turns CrowdNav's endless loop into `InfeasibleScenarioError`.
CROWDNAV_MAX_ATTEMPTS = 200_000


def _check_layout(layout: str) -> None:
    if layout not in LAYOUTS:
        raise ValueError(f"unknown scenario layout {layout!r}; choose one of {list(LAYOUTS)}")


class _Draws:
    """A generator's uniform doubles, read ahead in blocks and consumed in CrowdNav's order.

    Legacy `RandomState` gives the same doubles drawn one by one or as arrays, so reading ahead
    changes no value; `finish` puts the generator exactly after the doubles consumed (one state
    save and restore per layout, where rewinding after every placement cost two per pedestrian).
    """

    BLOCK = 512

    def __init__(self, rng: np.random.RandomState) -> None:
        self.rng = rng
        self.state = rng.get_state()
        self.buffer = rng.random_sample(self.BLOCK)
        self.used = 0

    def peek(self, n: int) -> np.ndarray:
        """The next `n` doubles, not consumed yet."""
        end = self.used + n
        if end > len(self.buffer):
            more = self.rng.random_sample(max(end - len(self.buffer), len(self.buffer)))
            self.buffer = np.concatenate((self.buffer, more))
        return self.buffer[self.used:end]

    def take(self, n: int) -> np.ndarray:
        out = self.peek(n)
        self.used += n
        return out

    def finish(self) -> None:
        """Leave the generator where drawing the consumed doubles one by one would have."""
        self.rng.set_state(self.state)
        if self.used:
            self.rng.random_sample(self.used)


def _crowdnav_place(
    draws: _Draws,
    per_candidate: int,
    make: Callable[[np.ndarray], np.ndarray],
    taken: np.ndarray,
    min_dist: np.ndarray,
) -> np.ndarray | None:
    """CrowdNav's rejection loop with its exact draws: the first candidate whose distance to every
    `taken` point is not below that point's `min_dist` (CrowdNav's `norm(...) < min_dist`), or
    None after CROWDNAV_MAX_ATTEMPTS.

    Candidates are looked at in batches for speed (the distance test compiled,
    `_crowd_jit.first_clear_kernel`); only the draws of the candidates up to the accepted one
    are consumed, so the next draw is CrowdNav's next draw.
    """
    from socnav_mj.crowd._crowd_jit import first_clear_kernel

    drawn = 0
    size = FIRST_BATCH
    while drawn < CROWDNAV_MAX_ATTEMPTS:
        size = min(size, CROWDNAV_MAX_ATTEMPTS - drawn)
        cand = make(draws.peek(size * per_candidate).reshape(size, per_candidate))
        k = first_clear_kernel(cand, taken, min_dist)
        if k >= 0:
            draws.take((k + 1) * per_candidate)
            return cand[k]
        draws.take(size * per_candidate)
        drawn += size
        size = min(2 * size, MAX_BATCH)
    return None


def _first_clear(candidates: np.ndarray, taken: np.ndarray, min_dist: float) -> int:
    """Index of the first candidate (K, 2) at least `min_dist` from every `taken` (M, 2), or -1."""
    if len(taken) == 0:
        return 0
    dx = candidates[:, 0:1] - taken[:, 0]  # (K, M)
    dy = candidates[:, 1:2] - taken[:, 1]
    ok = (dx * dx + dy * dy).min(axis=1) >= min_dist * min_dist  # (K,)
    k = int(ok.argmax())
    return k if ok[k] else -1


def circle_crossing(
    rng: np.random.RandomState,
    num_pedestrians: int,
    radius: float = 4.0,
    noise: float = 0.5,
    ped_radius: float = 0.3,
    robot_radius: float = 0.3,
    discomfort_dist: float = 0.2,
    v_pref: float = 1.0,
    layout: str = "batched",
) -> Scenario:
    """CrowdNav's circle crossing (`generate_circle_crossing_human`), with a bounded loop.

    Candidates are drawn (angle, then x and y noise per candidate) and the first that fits is
    kept, which is CrowdNav's rejection rule. Layout "batched" draws whole batches and drops the
    rest; "crowdnav" consumes exactly CrowdNav's draws (`_crowdnav_place`).
    """
    _check_layout(layout)
    if layout == "crowdnav":
        return _circle_crowdnav(
            rng, num_pedestrians, radius, noise, ped_radius, robot_radius, discomfort_dist, v_pref
        )
    min_dist = min_spacing(ped_radius, robot_radius, discomfort_dist)
    taken = np.empty((2 * num_pedestrians + 2, 2))  # positions and goals of placed agents
    taken[0], taken[1] = ROBOT_START, ROBOT_GOAL
    m = 2
    starts = np.empty((num_pedestrians, 2))
    for i in range(num_pedestrians):
        for batch in _batches():
            draws = rng.uniform(0.0, 1.0, size=(batch, 3))
            angle = 2.0 * np.pi * draws[:, 0]
            cand = (draws[:, 1:] - 0.5) * (v_pref * 2 * noise)
            cand[:, 0] += radius * np.cos(angle)
            cand[:, 1] += radius * np.sin(angle)
            k = _first_clear(cand, taken[:m], min_dist)
            if k >= 0:
                break
        else:
            raise _infeasible("circle", num_pedestrians, i, f"radius {radius} m")
        starts[i] = cand[k]
        taken[m], taken[m + 1] = cand[k], -cand[k]
        m += 2
    return Scenario("circle", starts, -starts)


def _circle_crowdnav(
    rng: np.random.RandomState,
    num_pedestrians: int,
    radius: float,
    noise: float,
    ped_radius: float,
    robot_radius: float,
    discomfort_dist: float,
    v_pref: float,
) -> Scenario:
    """Circle crossing drawing CrowdNav's numbers: per pedestrian and attempt angle, x noise,
    y noise; a start is refused within (its radius + the other's + discomfort) of any earlier
    agent's position or goal, the robot included."""
    taken = np.empty((2 * num_pedestrians + 2, 2))
    taken[0], taken[1] = ROBOT_START, ROBOT_GOAL
    limits = np.full(2 * num_pedestrians + 2, ped_radius + ped_radius + discomfort_dist)
    limits[:2] = ped_radius + robot_radius + discomfort_dist
    scale = v_pref * 2 * noise  # CrowdNav: (u - 0.5) * v_pref, i.e. noise 0.5

    def make(draws: np.ndarray) -> np.ndarray:
        angle = draws[:, 0] * np.pi * 2
        cand = np.empty((len(draws), 2))
        cand[:, 0] = radius * np.cos(angle) + (draws[:, 1] - 0.5) * scale
        cand[:, 1] = radius * np.sin(angle) + (draws[:, 2] - 0.5) * scale
        return cand

    starts = np.empty((num_pedestrians, 2))
    draws = _Draws(rng)
    try:
        for i in range(num_pedestrians):
            m = 2 + 2 * i
            start = _crowdnav_place(draws, 3, make, taken[:m], limits[:m])
            if start is None:
                raise _infeasible("circle", num_pedestrians, i, f"radius {radius} m")
            starts[i] = taken[m] = start
            taken[m + 1] = -start
    finally:
        draws.finish()
    return Scenario("circle", starts, -starts)


def square_crossing(
    rng: np.random.RandomState,
    num_pedestrians: int,
    width: float = 10.0,
    ped_radius: float = 0.3,
    robot_radius: float = 0.3,
    discomfort_dist: float = 0.2,
    layout: str = "batched",
) -> Scenario:
    """CrowdNav's square crossing (`generate_square_crossing_human`), with bounded loops.

    Per pedestrian: a sign draw (its side), a start loop against every earlier position and a goal
    loop against every earlier goal. Layout "batched" draws whole batches and drops the rest;
    "crowdnav" consumes exactly CrowdNav's draws (`_crowdnav_place`).
    """
    _check_layout(layout)
    if layout == "crowdnav":
        return _square_crowdnav(
            rng, num_pedestrians, width, ped_radius, robot_radius, discomfort_dist
        )
    min_dist = min_spacing(ped_radius, robot_radius, discomfort_dist)
    positions = np.empty((num_pedestrians + 1, 2))
    goals = np.empty((num_pedestrians + 1, 2))
    positions[0], goals[0] = ROBOT_START, ROBOT_GOAL

    def place(i: int, side: float, taken: np.ndarray, what: str) -> np.ndarray:
        for batch in _batches():
            cand = rng.uniform(0.0, 1.0, size=(batch, 2))
            cand[:, 0] *= width * 0.5 * side
            cand[:, 1] = (cand[:, 1] - 0.5) * width
            k = _first_clear(cand, taken, min_dist)
            if k >= 0:
                return cand[k]
        raise _infeasible("square", num_pedestrians, i, f"{what}, width {width} m")

    for i in range(num_pedestrians):
        sign = -1.0 if rng.uniform(0.0, 1.0) > 0.5 else 1.0
        positions[i + 1] = place(i, sign, positions[: i + 1], "start")
        goals[i + 1] = place(i, -sign, goals[: i + 1], "goal")
    return Scenario("square", positions[1:].copy(), goals[1:].copy())


def _square_crowdnav(
    rng: np.random.RandomState,
    num_pedestrians: int,
    width: float,
    ped_radius: float,
    robot_radius: float,
    discomfort_dist: float,
) -> Scenario:
    """Square crossing drawing CrowdNav's numbers (sign, then x, y per start attempt, then x, y
    per goal attempt), with CrowdNav's per-agent distances (its radius + the other's +
    discomfort)."""
    positions = np.empty((num_pedestrians + 1, 2))
    goals = np.empty((num_pedestrians + 1, 2))
    positions[0], goals[0] = ROBOT_START, ROBOT_GOAL
    limits = np.full(num_pedestrians + 1, ped_radius + ped_radius + discomfort_dist)
    limits[0] = ped_radius + robot_radius + discomfort_dist

    def maker(side: float) -> Callable[[np.ndarray], np.ndarray]:
        def make(draws: np.ndarray) -> np.ndarray:
            cand = np.empty_like(draws)
            cand[:, 0] = draws[:, 0] * width * 0.5 * side
            cand[:, 1] = (draws[:, 1] - 0.5) * width
            return cand

        return make

    draws = _Draws(rng)
    try:
        for i in range(num_pedestrians):
            sign = -1.0 if draws.take(1)[0] > 0.5 else 1.0
            for what, side, points in (("start", sign, positions), ("goal", -sign, goals)):
                point = _crowdnav_place(draws, 2, maker(side), points[: i + 1], limits[: i + 1])
                if point is None:
                    raise _infeasible("square", num_pedestrians, i, f"{what}, width {width} m")
                points[i + 1] = point
    finally:
        draws.finish()
    return Scenario("square", positions[1:].copy(), goals[1:].copy())


@dataclass(frozen=True)
class CorridorFlow:
    """The corridor's re-entry rule, which keeps the two-way flow going all episode.

    A pedestrian walking +y has its goal at y = +half_length and re-enters at y = -half_length
    (and the mirror image for -y), at a fresh lateral offset in [-lateral_spread, lateral_spread].
    It re-enters once it is within `arrive_tolerance` of its goal; the entry point must be
    `min_gap` clear of every other pedestrian and of the robot, otherwise it waits at its end and
    tries again on the next step. half_length 7 m puts the turn-around 3 m beyond the robot's start and goal, so
    re-entries never teleport a pedestrian next to the robot's route ends.
    """

    half_length: float = 7.0
    lateral_spread: float = 0.25
    arrive_tolerance: float = 0.3
    min_gap: float = 0.8
    entry_attempts: int = 8

    def entry(self, rng: np.random.RandomState, direction: float) -> tuple[np.ndarray, np.ndarray]:
        """A fresh (start, goal) pair for a pedestrian walking in `direction` (+1 or -1)."""
        x = rng.uniform(-self.lateral_spread, self.lateral_spread)
        start = np.array([x, -direction * self.half_length])
        goal = np.array([x, direction * self.half_length])
        return start, goal


def corridor(
    rng: np.random.RandomState,
    num_pedestrians: int,
    flow: CorridorFlow | None = None,
    ped_radius: float = 0.3,
    robot_radius: float = 0.3,
    discomfort_dist: float = 0.2,
) -> Scenario:
    """Two-way flow along the centre line; even-indexed pedestrians walk -y (oncoming).

    Pedestrians of one direction start evenly spaced along the corridor (a random common phase,
    plus up to a quarter spacing of jitter each), so the flow is steady from the first step: a
    uniform draw lets them bunch up and leaves the robot's zone empty for seconds at a time.
    """
    flow = flow or CorridorFlow()
    min_dist = min_spacing(ped_radius, robot_radius, discomfort_dist)
    length = 2.0 * flow.half_length
    directions = np.where(np.arange(num_pedestrians) % 2 == 0, -1.0, 1.0)
    phase0 = {d: rng.uniform(0.0, 1.0) for d in (-1.0, 1.0)}
    rank = np.zeros(num_pedestrians, dtype=int)
    count = {d: int(np.sum(directions == d)) for d in (-1.0, 1.0)}
    for d in (-1.0, 1.0):
        rank[directions == d] = np.arange(count[d])
    taken = np.empty((num_pedestrians + 2, 2))
    taken[0], taken[1] = ROBOT_START, ROBOT_GOAL
    starts = np.empty((num_pedestrians, 2))
    goals = np.empty((num_pedestrians, 2))
    for i in range(num_pedestrians):
        d = directions[i]
        spacing = 1.0 / max(count[d], 1)
        for batch in _batches():
            draws = rng.uniform(0.0, 1.0, size=(batch, 2))
            phase = (phase0[d] + rank[i] * spacing + (draws[:, 1] - 0.5) * 0.5 * spacing) % 1.0
            cand = np.empty((batch, 2))
            cand[:, 0] = (2.0 * draws[:, 0] - 1.0) * flow.lateral_spread
            cand[:, 1] = -d * flow.half_length + d * phase * length
            k = _first_clear(cand, taken[: i + 2], min_dist)
            if k >= 0:
                break
        else:
            raise _infeasible("corridor", num_pedestrians, i, f"length {length} m")
        starts[i] = taken[i + 2] = cand[k]
        goals[i] = (cand[k, 0], d * flow.half_length)
    return Scenario("corridor", starts, goals)


GENERATORS = {"circle": circle_crossing, "square": square_crossing, "corridor": corridor}


def generate(kind: str, rng: np.random.RandomState, num_pedestrians: int, **params) -> Scenario:
    """Dispatch to a generator by name with the task's parameters."""
    if kind not in GENERATORS:
        raise ValueError(f"unknown scenario {kind!r}; choose one of {sorted(GENERATORS)}")
    if kind == "corridor":
        flow = params.pop("flow", None) or {}
        params["flow"] = flow if isinstance(flow, CorridorFlow) else CorridorFlow(**flow)
    for restart in range(MAX_RESTARTS):
        try:
            return GENERATORS[kind](rng, num_pedestrians, **params)
        except InfeasibleScenarioError:
            if restart == MAX_RESTARTS - 1:
                raise
    raise AssertionError("unreachable")
