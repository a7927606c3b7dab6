"""ORCA pedestrians that move as CrowdNav's humans do (python-rvo2 semantics, numpy, float64).

CrowdNav (`crowd_sim/envs/policy/orca.py`) gives every human a private RVO2 simulator each step:
agent 0 is the human (radius r + 0.01 + safety_space, max speed its own v_pref, its last
velocity), the others are the humans it observes (same inflated radius, their last velocity), and
one `doStep` yields agent 0's new velocity. RVO2's velocity solve reads only the neighbours'
positions, velocities and radii, so this equals one ORCA solve per human with every other human
as a reciprocal neighbour, all computed from the same state (synchronous update). This module
does that for all humans at once:

1. neighbours: the `max_neighbors` nearest others strictly within `neighbor_dist` (RVO2's
   kd-tree query);
2. one ORCA half-plane per neighbour (van den Berg et al. 2011; RVO2's `Agent::computeNewVelocity`):
   the velocity-obstacle cut-off circle or a leg for the time horizon `time_horizon`, and, when
   the two discs already overlap, the cut-off circle of one time step `dt`; each agent takes
   half of the avoidance (point = v + u / 2);
3. the 2-D linear program: the velocity closest to the preferred one inside every half-plane and
   the max-speed disc (RVO2's `linearProgram2`); when that is empty, the velocity in the disc
   that minimises the largest half-plane violation (`linearProgram3`).

RVO2 solves step 3 incrementally, one agent and one line at a time. Here it is solved for all
agents at once, from the same optimality facts: the closest-point optimum is unique and lies
on a line the clipped preferred velocity violates, where it is linearProgram1 against all other
lines; the least-violation optimum is a vertex (one line on the circle, two lines on the circle,
or three lines inside), enumerated for all conflicting agents at once, or, when only a few
agents conflict, found by RVO2's incremental linearProgram3 on plain floats, which is cheaper
then. `reference_linear_program`, a line-by-line port of RVO2's three programs, is the
yardstick the tests hold every solver to (equal to 1e-7 m/s).

Positions are integrated as CrowdNav does (`Agent.step`: p + v dt, with v the new velocity; the
rvo2 simulator's own positions are discarded), and the preferred velocity is CrowdNav's: the
vector to the goal, normalised to 1 m/s when the goal is farther than 1 m (so the human slows down
linearly inside 1 m and is pushed around reciprocally once there; CrowdNav never stops a human).

RVO2 computes in float32 and this module in float64. One step from the same state agrees to
about 1e-6 m, except where linearProgram3 meets nearly parallel lines: there RVO2's float32
rounding reaches a few mm/s (it even returns speeds up to 1.0025 with max speed 1). In a dense
crowd such a difference grows, so a few replayed cases leave CrowdNav's paths after a while.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: RVO2's `RVO_EPSILON`: lines closer to parallel than this are treated as parallel
RVO_EPSILON = 1e-5


def preferred_velocities(
    positions: np.ndarray, goals: np.ndarray, pref_speed: float = 1.0
) -> np.ndarray:
    """CrowdNav's preferred velocity: towards the goal, magnitude min(pref_speed, distance).

    CrowdNav normalises the goal vector to unit length when it is longer than 1 (its unit is
    1 m/s whatever v_pref is; v_pref only caps the speed through rvo2's max speed) and keeps it
    as is inside 1 m. An agent exactly at its goal gets (0, 0), never a division by zero.
    """
    return _as_xy(_preferred(_as_complex(positions), _as_complex(goals), pref_speed))


def _det(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


@dataclass
class OrcaCrowd:
    """CrowdNav-equivalent ORCA for a crowd of identical humans (RVO2 settings of CrowdNav).

    `radius` is the humans' body radius; RVO2 sees `radius + radius_inflation + safety_space`
    (CrowdNav adds 0.01 m to every agent it puts in the simulator, on both sides of a pair).
    `max_speed` caps the ORCA velocity (the radius of the linear program's disc); None means
    `v_pref`, because CrowdNav gives a human's own rvo2 agent max speed = its v_pref. Unlike
    navground's ORCA the cap is not the preferred speed, so a slow or resting human can still
    speed up to dodge. `time_horizon_obst` is kept for parity with RVO2; there are no static
    obstacles.
    """

    radius: float = 0.3
    v_pref: float = 1.0
    neighbor_dist: float = 10.0
    max_neighbors: int = 10
    time_horizon: float = 5.0
    time_horizon_obst: float = 5.0
    safety_space: float = 0.0
    max_speed: float | None = None
    radius_inflation: float = 0.01
    pref_speed: float = 1.0
    #: "numba": the compiled RVO2 loop of `_orca_jit` (several times cheaper); "numpy": the
    #: vectorised solver below, the reference the compiled one is tested against
    backend: str = "numba"

    #: rows infeasible on the last step: an index array, or the compiled step's boolean mask
    #: (turned into indices when `last_infeasible` is read, so the step itself never pays it)
    _infeasible: np.ndarray | None = field(default=None, init=False, repr=False)
    _mask: np.ndarray | None = field(default=None, init=False, repr=False)  # `advance`'s buffer

    @property
    def last_infeasible(self) -> np.ndarray | None:
        """Agents (rows) whose linear program was infeasible on the last step (linearProgram3)."""
        if self._infeasible is not None and self._infeasible.dtype == np.bool_:
            self._infeasible = np.flatnonzero(self._infeasible)
        return self._infeasible

    @last_infeasible.setter
    def last_infeasible(self, rows: np.ndarray | None) -> None:
        self._infeasible = rows

    @property
    def rvo_radius(self) -> float:
        """The radius an agent has in RVO2 (body + CrowdNav's 0.01 m + safety space)."""
        return self.radius + self.radius_inflation + self.safety_space

    @property
    def speed_cap(self) -> float:
        return self.v_pref if self.max_speed is None else self.max_speed

    # -- one ORCA solve for every agent -----------------------------------------------------
    def step(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        preferred_velocities: np.ndarray,
        dt: float,
        extra_positions: np.ndarray | None = None,
        extra_velocities: np.ndarray | None = None,
        extra_radii: np.ndarray | float | None = None,
    ) -> np.ndarray:
        """New velocities (N, 2) of N agents, from one synchronous ORCA solve.

        `extra_*` are agents that are sensed but not solved for (a visible robot, as CrowdNav
        adds it to each human's simulator): body radii, inflated here like every rvo2 agent.
        """
        if self.backend == "numba":
            return self._step_jit(positions, velocities, preferred_velocities, dt,
                                  extra_positions, extra_velocities, extra_radii)
        if self.backend != "numpy":
            raise ValueError(f"unknown OrcaCrowd backend {self.backend!r}: 'numba' or 'numpy'")
        z, w, pref = _as_complex(positions), _as_complex(velocities), _as_complex(
            preferred_velocities)
        extra = None
        if extra_positions is not None and len(extra_positions):
            ez = _as_complex(extra_positions)
            er = np.broadcast_to(np.asarray(extra_radii, dtype=np.float64), ez.shape)
            extra = (ez, _as_complex(extra_velocities),
                     er + self.radius_inflation + self.safety_space)
        return _as_xy(self.step_complex(z, w, pref, dt, extra))

    def advance(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        goals: np.ndarray,
        dt: float,
        robot: np.ndarray | None = None,
        robot_radius: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """CrowdNav's human step: new (positions, velocities) (N, 2) after one step of `dt`.

        CrowdNav's preferred velocities towards `goals`, one synchronous ORCA solve, then
        p += v dt (`simulate`'s loop body). `robot` (x, y, vx, vy) is a sensed, unmoved agent
        of body radius `robot_radius` (a visible robot). With the numba backend it is one
        compiled call, equal bit for bit to the three numpy steps it replaces.
        """
        if self.backend != "numba":
            extra: tuple = (None, None, None)
            if robot is not None:
                r = np.asarray(robot, dtype=np.float64)
                extra = (r[None, :2], r[None, 2:], robot_radius)
            v = self.step(positions, velocities,
                          preferred_velocities(positions, goals, self.pref_speed), dt, *extra)
            return positions + v * dt, v
        global _crowd_step_kernel
        if _crowd_step_kernel is None:  # numba, imported and loaded on the first compiled step
            from socnav_mj.crowd._orca_jit import crowd_step_kernel as _crowd_step_kernel
        if robot is None:
            sensed, sensed_radius = _NO_ROBOT, 0.0
        else:
            sensed = np.asarray(robot, dtype=np.float64).reshape(1, 4)
            sensed_radius = float(robot_radius) + self.radius_inflation + self.safety_space
        n = len(positions)
        mask = self._mask
        if mask is None or len(mask) != n:
            mask = self._mask = np.zeros(n, dtype=np.bool_)
        self._infeasible = mask  # read back as indices by `last_infeasible`
        out = _crowd_step_kernel(
            positions, velocities, goals, sensed, sensed_radius, self.rvo_radius,
            float(self.pref_speed), float(self.speed_cap), float(self.neighbor_dist),
            int(self.max_neighbors), float(self.time_horizon), float(dt), mask)
        return out[0], out[1]

    def _step_jit(self, positions, velocities, pref, dt, extra_positions, extra_velocities,
                  extra_radii) -> np.ndarray:
        """`step` through the compiled kernel (one call; same lines and programs as RVO2)."""
        from socnav_mj.crowd._orca_jit import step_kernel

        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        vel = np.asarray(velocities, dtype=np.float64).reshape(-1, 2)
        n = len(pos)
        radii = np.full(n, self.rvo_radius)
        if extra_positions is not None and len(extra_positions):
            epos = np.asarray(extra_positions, dtype=np.float64).reshape(-1, 2)
            er = np.broadcast_to(np.asarray(extra_radii, dtype=np.float64), (len(epos),))
            pos = np.concatenate([pos, epos])
            vel = np.concatenate([vel, np.asarray(extra_velocities, np.float64).reshape(-1, 2)])
            radii = np.concatenate([radii, er + self.radius_inflation + self.safety_space])
        infeasible = np.zeros(n, dtype=np.bool_)
        out = step_kernel(np.ascontiguousarray(pos), np.ascontiguousarray(vel), radii, n,
                          np.ascontiguousarray(pref, dtype=np.float64).reshape(-1, 2),
                          float(self.speed_cap), float(self.neighbor_dist),
                          int(self.max_neighbors), float(self.time_horizon), float(dt),
                          infeasible)
        self.last_infeasible = np.flatnonzero(infeasible)
        return out

    def step_complex(
        self,
        z: np.ndarray,
        w: np.ndarray,
        pref: np.ndarray,
        dt: float,
        extra: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """`step` on complex arrays (N,) x + iy: the loop that keeps its state complex skips two
        conversions per step. `extra` = (positions, velocities, inflated radii) of sensed agents."""
        n = len(z)
        if extra is not None:
            all_z, all_w = np.concatenate([z, extra[0]]), np.concatenate([w, extra[1]])
            all_r = np.concatenate([np.full(n, self.rvo_radius), extra[2]])
        else:
            all_z, all_w, all_r = z, w, None
        k = min(self.max_neighbors, len(all_z) - 1)
        cap = self.speed_cap
        self.last_infeasible = np.zeros(0, dtype=np.intp)
        if n == 0 or k <= 0:
            return _clip(pref, cap)
        with np.errstate(all="ignore"):  # masked-out branches may divide by zero
            d, q = self._orca_lines(z, w, all_z, all_w, all_r, k, dt)
            new_v, infeasible = _linear_program2(d, q, pref, cap)
            if len(infeasible):  # RVO2's linearProgram3: the least violation
                new_v[infeasible] = _least_violations(d[:, infeasible], q[:, infeasible],
                                                      pref[infeasible], cap)
        self.last_infeasible = infeasible
        return new_v

    def _orca_lines(
        self,
        z: np.ndarray,
        w: np.ndarray,
        all_z: np.ndarray,
        all_w: np.ndarray,
        all_r: np.ndarray | None,
        k: int,
        dt: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """ORCA half-planes of every agent: direction d and point q, complex (K, N).

        Neighbours: RVO2's `computeNeighbors` keeps the `max_neighbors` nearest agents whose
        squared distance is strictly below neighbor_dist^2. The lines are those of
        `computeNewVelocity` (the linear programs below do not depend on their order). An
        agent with fewer neighbours gets neutral lines that no velocity in the disc violates.
        """
        n, m = len(z), len(all_z)
        rel = all_z[None, :] - z[:, None]  # (N, M): neighbour minus self
        d2 = (rel * rel.conj()).real
        if k < m - 1:
            d2.flat[:: m + 1] = np.inf  # never pick oneself
            nbr = np.argpartition(d2, k - 1, axis=1)[:, :k].T  # (K, N)
        else:
            nbr = _others(n, m)
        flat = nbr + np.arange(0, n * m, m)
        dist_sq = d2.ravel()[flat]
        r = rel.ravel()[flat]
        valid = dist_sq < self.neighbor_dist * self.neighbor_dist
        u_rel = w - all_w[nbr]  # relative velocity: self minus neighbour
        cr = 2.0 * self.rvo_radius if all_r is None else self.rvo_radius + all_r[nbr]
        cr_sq = cr * cr

        # No overlap: w from the cut-off centre (relative position / tau) to the velocity.
        inv_tau = 1.0 / self.time_horizon
        wv = u_rel - inv_tau * r
        w_len = np.abs(wv)
        w_r = wv * r.conj()  # real: w . r; imaginary: det(r, w)
        # RVO2's test dot < 0 and dot^2 > cr^2 |w|^2, i.e. dot < -cr |w|
        cutoff = w_r.real < -cr * w_len
        unit_w = wv / w_len
        # legs: the left one is r (leg + i cr) / |r|^2, the right one r (-leg + i cr) / |r|^2
        leg = np.sqrt(dist_sq - cr_sq)
        leg_dir = r * (np.where(w_r.imag > 0.0, leg, -leg) + 1j * cr) / dist_sq
        dot2 = (u_rel * leg_dir.conj()).real
        d = np.where(cutoff, -1j * unit_w, leg_dir)
        u = np.where(cutoff, (cr * inv_tau - w_len) * unit_w, dot2 * leg_dir - u_rel)

        collide = (dist_sq <= cr_sq) & valid
        if collide.any():  # overlapping discs: cut-off circle of one time step
            inv_dt = 1.0 / dt
            cw = u_rel - inv_dt * r
            cw_len = np.abs(cw)
            # RVO2 divides by |w| unguarded; |w| = 0 needs coincident centres moving alike.
            # Use the x axis then rather than NaN.
            unit_cw = np.where(cw_len > 0.0, cw / cw_len, 1.0)
            d = np.where(collide, -1j * unit_cw, d)
            u = np.where(collide, (cr * inv_dt - cw_len) * unit_cw, u)
        # an absent neighbour: the line v_y >= -1e6, met by every velocity in the disc
        return np.where(valid, d, 1.0), np.where(valid, w + 0.5 * u, -1e6j)

    # -- CrowdNav's human loop --------------------------------------------------------------
    def simulate(
        self, starts: np.ndarray, goals: np.ndarray, steps: int, dt: float
    ) -> np.ndarray:
        """Positions (steps + 1, N, 2) of humans released at rest at `starts`, as CrowdNav moves them.

        Each step: preferred velocity from the current positions, one synchronous ORCA solve,
        then p <- p + v dt and the stored velocity <- v (CrowdNav's `Human.step` with an
        ActionXY). Goals are never reassigned and nobody stops at the goal.
        """
        if self.backend == "numba":
            p = np.array(starts, dtype=np.float64).reshape(-1, 2)
            g = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
            v = np.zeros_like(p)
            path = np.empty((steps + 1, *p.shape))
            path[0] = p
            for t in range(steps):
                v = self.step(p, v, preferred_velocities(p, g, self.pref_speed), dt)
                p = p + v * dt
                path[t + 1] = p
            return path
        z = _as_complex(starts).copy()
        g = _as_complex(goals)
        w = np.zeros_like(z)
        out = np.empty((steps + 1, len(z)), dtype=np.complex128)
        out[0] = z
        for t in range(steps):
            w = self.step_complex(z, w, _preferred(z, g, self.pref_speed), dt)
            z = z + w * dt
            out[t + 1] = z
        return out.view(np.float64).reshape(steps + 1, -1, 2)


#: the sensed-robot rows of `advance` when the robot is invisible
_NO_ROBOT = np.zeros((0, 4))
#: `_orca_jit.crowd_step_kernel`, once `advance` has imported it
_crowd_step_kernel = None

_OTHERS: dict[tuple[int, int], np.ndarray] = {}


def _others(n: int, m: int) -> np.ndarray:
    """(M - 1, N) indices of every agent but oneself, for crowds within max_neighbors."""
    if (n, m) not in _OTHERS:
        _OTHERS[n, m] = np.array([[j for j in range(m) if j != a] for a in range(n)]).T.copy()
    return _OTHERS[n, m]


def _as_complex(xy) -> np.ndarray:
    """(N, 2) float rows as N complex numbers x + iy (one array op per 2-D vector op)."""
    a = np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2)
    return a.view(np.complex128)[:, 0]


def _as_xy(z: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(z).view(np.float64).reshape(-1, 2)


def _preferred(z: np.ndarray, g: np.ndarray, pref_speed: float) -> np.ndarray:
    delta = g - z
    dist = np.abs(delta)
    return np.where(dist > pref_speed, delta * (pref_speed / np.maximum(dist, 1e-300)), delta)


def _clip(z: np.ndarray, cap: float) -> np.ndarray:
    """Velocities scaled down onto the disc |v| <= cap (RVO2's start of linearProgram2)."""
    speed = np.abs(z)
    return np.where(speed > cap, z * (cap / np.maximum(speed, 1e-300)), z)


def _linear_program2(
    d: np.ndarray, q: np.ndarray, pref: np.ndarray, cap: float
) -> tuple[np.ndarray, np.ndarray]:
    """RVO2's linearProgram2 for every agent: the velocity closest to `pref` inside every
    half-plane and the disc |v| <= cap. d, q: (K, N) lines. Returns (velocities, infeasible).

    A line (direction d, point q) admits v when det(d, q - v) <= 0 (RVO2's test). The clipped
    preferred velocity is kept when it violates no line, as RVO2 does. Otherwise the optimum
    lies on some line, and on line k it is RVO2's linearProgram1 taken against *all* other
    lines: the projection of pref clamped to the segment that the disc and the other
    half-planes leave. The best of those points is the optimum, which RVO2's incremental
    solver also reaches (it is unique). Agents with no admissible segment are infeasible.
    """
    v0 = _clip(pref, cap)
    dc = d.conj()
    violated = (dc * (q - v0)).imag > 0.0  # (K, N)
    line, agent = np.nonzero(violated)  # the optimum lies on a line that v0 violates
    if len(agent) == 0:
        return v0, agent
    # one linearProgram1 per (violated line k, agent): k's terms (P,), all lines i (K, P)
    dk, qk, dck, pk = d[line, agent], q[line, agent], dc[line, agent], pref[agent]
    D_i, Q_i = d[:, agent], q[:, agent]
    dot = (qk * dck).real
    disc = dot * dot + cap * cap - (qk * qk.conj()).real  # < 0: the disc misses line k
    root = np.sqrt(np.maximum(disc, 0.0))
    # RVO2's terms: denominator det(d_k, d_i), numerator det(d_i, q_k - q_i), parallel if
    # |den| <= RVO_EPSILON (line k against itself is parallel with numerator 0: no bound)
    den = (dck * D_i).imag
    num = (D_i.conj() * (qk - Q_i)).imag
    parallel = np.abs(den) <= RVO_EPSILON
    t = num / np.where(parallel, 1.0, den)  # no NaN: they slow every reduction down
    t_right = np.minimum(-dot + root, np.where(den > RVO_EPSILON, t, np.inf).min(axis=0))
    t_left = np.maximum(-dot - root, np.where(den < -RVO_EPSILON, t, -np.inf).max(axis=0))
    blocked = (parallel & (num < 0.0)).any(axis=0)
    ok = (t_left <= t_right) & ~blocked & (disc >= 0.0)
    tp = np.minimum(np.maximum((dck * (pk - qk)).real, t_left), t_right)
    cand = qk + tp * dk
    cost = np.full(violated.shape, np.inf)
    cost[line, agent] = np.where(ok, np.abs(cand - pk), np.inf)
    best = cost.argmin(axis=0)
    rows = np.flatnonzero(violated.any(axis=0))
    points = np.empty(violated.shape, dtype=np.complex128)
    points[line, agent] = cand
    result = v0.copy()
    result[rows] = points[best[rows], rows]
    return result, rows[np.isinf(cost[best[rows], rows])]


_INDEX_SETS: dict[int, tuple[np.ndarray, ...]] = {}


def _index_sets(k: int) -> tuple[np.ndarray, ...]:
    """Flat (row-major k x k) indices of line pairs: (i, j, ij) for i < j, and (a, ab, ae, be,
    ea) for triples a < b < e."""
    if k not in _INDEX_SETS:
        i, j = np.triu_indices(k, 1)
        a, b, e = np.array([(a, b, e) for a in range(k) for b in range(a + 1, k)
                            for e in range(b + 1, k)], dtype=np.intp).reshape(-1, 3).T
        _INDEX_SETS[k] = (i, j, i * k + j, a, a * k + b, a * k + e, b * k + e, e * k + a)
    return _INDEX_SETS[k]


def _linear_program3(d: np.ndarray, q: np.ndarray, cap: float) -> np.ndarray:
    """RVO2's linearProgram3 for infeasible agents: the velocity in the disc that minimises
    the largest violation det(d_j, q_j - v) over the lines (K, R) (a 3-D linear program in
    velocity and violation, which RVO2 solves incrementally).

    Its optimum is a vertex: the disc point that best meets a single line (cap n_i, with
    n = i d the line's inward normal), a point of the circle where two lines are equally
    violated, or a point inside where three are. The single-line points are scored first;
    a two- or three-line vertex is scored only if it meets the optimality conditions (on the
    circle, v in the cone of the two normals; inside, the three normals surround the origin)
    and its own lines' violation is below the best score so far.
    """
    k, n_rows = d.shape
    nv = 1j * d  # violation_j(v) = c_j - n_j . v
    nvc = nv.conj()
    c = (nvc * q).real
    rows = np.arange(n_rows)
    # pairwise terms, (k * k, R): conj(n_x) n_y holds n_x . n_y and det(n_x, n_y)
    gram = (nvc[:, None, :] * nv[None, :, :]).reshape(k * k, n_rows)
    det = gram.imag
    diff_n = (nv[:, None, :] - nv[None, :, :]).reshape(k * k, n_rows)
    diff_c = (c[:, None, :] - c[None, :, :]).reshape(k * k, n_rows)
    worst = (c[:, None, :] - cap * gram.real.reshape(k, k, n_rows)).max(axis=0)  # (K, R)
    best_single = worst.argmin(axis=0)
    upper = worst[best_single, rows]
    i, j, ij, a, ab, ae, be, ea = _index_sets(k)
    # circle points where lines i and j are equally violated: m . v = f with m = n_i - n_j
    m, f, span = diff_n[ij], diff_c[ij], det[ij]
    m_sq = (m * m.conj()).real
    foot = m * (f / m_sq)
    along = -1j * m * np.sqrt((cap * cap - f * f / m_sq) / m_sq)  # NaN off the circle
    pair = np.stack([foot + along, foot - along])  # (2, P, R)
    ni_c = nvc[i]
    in_cone = ((pair.conj() * nv[j]).imag * span >= 0.0) & ((ni_c * pair).imag * span >= 0.0)
    keep_pair = in_cone & (c[i] - (ni_c * pair).real < upper)  # NaN fails
    # three lines equally violated: (n_a - n_b) . v = c_a - c_b, (n_a - n_e) . v = c_a - c_e
    s1, s2, s3 = det[ab], det[be], det[ea]
    surround = np.minimum(np.minimum(s1, s2), s3) * np.maximum(np.maximum(s1, s2), s3) >= 0.0
    m1, m2 = diff_n[ab], diff_n[ae]
    vertex = -1j * (diff_c[ab] * m2 - diff_c[ae] * m1) / (s1 + s2 + s3)
    keep_vertex = surround & (np.abs(vertex) <= cap) & (c[a] - (nvc[a] * vertex).real < upper)
    cand = np.concatenate([pair.reshape(-1, n_rows), vertex])
    kc, kr = np.nonzero(np.concatenate([keep_pair.reshape(-1, n_rows), keep_vertex]))
    result = cap * nv[best_single, rows]
    if len(kc):
        v = cand[kc, kr]
        score = np.full(cand.shape, np.inf)
        score[kc, kr] = (c[:, kr] - (nvc[:, kr] * v).real).max(axis=0)
        best = score.argmin(axis=0)
        better = score[best, rows] < upper
        result[better] = cand[best[better], rows[better]]
    return result


#: up to this many infeasible agents, linearProgram3 runs on plain floats one agent at a time
#: (about 18 us each); beyond, the vectorised vertex enumeration (about 80 us + 10 us each) wins
SCALAR_LP3_MAX = 6


def _least_violations(d: np.ndarray, q: np.ndarray, pref: np.ndarray, cap: float) -> np.ndarray:
    """linearProgram3 for the infeasible agents (lines (K, R)), by the cheaper of two solvers."""
    if d.shape[1] > SCALAR_LP3_MAX:
        return _linear_program3(d, q, cap)
    start = _clip(pref, cap)
    dx, dy, qx, qy = d.real.T.tolist(), d.imag.T.tolist(), q.real.T.tolist(), q.imag.T.tolist()
    return np.array([complex(*_least_violation(dx[a], dy[a], qx[a], qy[a], cap,
                                               start[a].real, start[a].imag))
                     for a in range(len(start))])


def _least_violation(dx: list[float], dy: list[float], qx: list[float], qy: list[float],
                     cap: float, vx: float, vy: float) -> tuple[float, float]:
    """RVO2's linearProgram3 for one agent, on plain floats (cheaper than `_linear_program3`
    for a handful of agents), started from (vx, vy) with every line still to check.

    The nested linearProgram2 / linearProgram1 in direction mode are written out. Started
    anywhere, the incremental solve ends at the same least-violation optimum, since the
    first line it takes up is one the start violates.
    """
    eps = RVO_EPSILON
    distance = 0.0
    sqrt = math.sqrt
    for i in range(len(dx)):
        dix, diy, qix, qiy = dx[i], dy[i], qx[i], qy[i]
        if dix * (qiy - vy) - diy * (qix - vx) <= distance:
            continue
        # lines where line i and an earlier line j are equally violated
        px_: list[float] = []
        py_: list[float] = []
        pdx: list[float] = []
        pdy: list[float] = []
        for j in range(i):
            djx, djy, qjx, qjy = dx[j], dy[j], qx[j], qy[j]
            det = dix * djy - diy * djx
            if -eps <= det <= eps:
                if dix * djx + diy * djy > 0.0:
                    continue
                px, py = 0.5 * (qix + qjx), 0.5 * (qiy + qjy)
            else:
                s = (djx * (qiy - qjy) - djy * (qix - qjx)) / det
                px, py = qix + s * dix, qiy + s * diy
            ex, ey = djx - dix, djy - diy
            norm = sqrt(ex * ex + ey * ey)
            pdx.append(ex / norm)
            pdy.append(ey / norm)
            px_.append(px)
            py_.append(py)
        # linearProgram2 in direction mode: go as far as possible along (-d_i.y, d_i.x)
        ox, oy = -diy, dix
        rx, ry = ox * cap, oy * cap
        solved = True
        for m in range(len(pdx)):
            mdx, mdy, mqx, mqy = pdx[m], pdy[m], px_[m], py_[m]
            if mdx * (mqy - ry) - mdy * (mqx - rx) <= 0.0:
                continue
            dot = mqx * mdx + mqy * mdy
            disc = dot * dot + cap * cap - (mqx * mqx + mqy * mqy)
            if disc < 0.0:
                solved = False
                break
            root = sqrt(disc)
            t_left, t_right = -dot - root, -dot + root
            for n in range(m):
                ndx, ndy = pdx[n], pdy[n]
                den = mdx * ndy - mdy * ndx
                num = ndx * (mqy - py_[n]) - ndy * (mqx - px_[n])
                if -eps <= den <= eps:
                    if num < 0.0:
                        solved = False
                        break
                    continue
                t = num / den
                if den >= 0.0:
                    t_right = min(t_right, t)
                else:
                    t_left = max(t_left, t)
                if t_left > t_right:
                    solved = False
                    break
            if not solved:
                break
            t = t_right if ox * mdx + oy * mdy > 0.0 else t_left
            rx, ry = mqx + t * mdx, mqy + t * mdy
        if solved:  # otherwise float error: RVO2 keeps the current result
            vx, vy = rx, ry
        distance = dix * (qiy - vy) - diy * (qix - vx)
    return vx, vy


# -- RVO2's linear programs, line by line (scalar; for infeasible agents and for tests) --------
Line = tuple[float, float, float, float]  # direction x, y, point x, y


def _lp1(lines: list[Line], no: int, radius: float, opt: tuple[float, float],
         direction_opt: bool) -> tuple[float, float] | None:
    """RVO2's linearProgram1: the best point on line `no` under lines < no and the disc."""
    dx, dy, qx, qy = lines[no]
    dot = qx * dx + qy * dy
    disc = dot * dot + radius * radius - (qx * qx + qy * qy)
    if disc < 0.0:
        return None  # the max-speed circle misses the line
    root = math.sqrt(disc)
    t_left, t_right = -dot - root, -dot + root
    for i in range(no):
        idx, idy, iqx, iqy = lines[i]
        den = _det(dx, dy, idx, idy)
        num = _det(idx, idy, qx - iqx, qy - iqy)
        if abs(den) <= RVO_EPSILON:  # (almost) parallel
            if num < 0.0:
                return None
            continue
        t = num / den
        if den >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return None
    if direction_opt:
        t = t_right if opt[0] * dx + opt[1] * dy > 0.0 else t_left
    else:
        t = dx * (opt[0] - qx) + dy * (opt[1] - qy)
        t = min(max(t, t_left), t_right)
    return qx + t * dx, qy + t * dy


def _lp2(lines: list[Line], radius: float, opt: tuple[float, float], direction_opt: bool,
         result: tuple[float, float] | None = None) -> tuple[int, tuple[float, float]]:
    """RVO2's linearProgram2: (index of the first line that fails, or len(lines); result)."""
    ox, oy = opt
    if direction_opt:
        result = (ox * radius, oy * radius)
    elif ox * ox + oy * oy > radius * radius:
        norm = math.hypot(ox, oy)
        result = (ox / norm * radius, oy / norm * radius)
    else:
        result = (ox, oy)
    for i, (dx, dy, qx, qy) in enumerate(lines):
        if _det(dx, dy, qx - result[0], qy - result[1]) > 0.0:
            new = _lp1(lines, i, radius, opt, direction_opt)
            if new is None:
                return i, result
            result = new
    return len(lines), result


def _lp3(lines: list[Line], begin: int, radius: float,
         result: tuple[float, float]) -> tuple[float, float]:
    """RVO2's linearProgram3 (no obstacle lines): minimise the largest violation."""
    distance = 0.0
    for i in range(begin, len(lines)):
        dx, dy, qx, qy = lines[i]
        if _det(dx, dy, qx - result[0], qy - result[1]) > distance:
            proj: list[Line] = []
            for j in range(i):
                jdx, jdy, jqx, jqy = lines[j]
                det = _det(dx, dy, jdx, jdy)
                if abs(det) <= RVO_EPSILON:
                    if dx * jdx + dy * jdy > 0.0:
                        continue  # same direction
                    px, py = 0.5 * (qx + jqx), 0.5 * (qy + jqy)
                else:
                    s = _det(jdx, jdy, qx - jqx, qy - jqy) / det
                    px, py = qx + s * dx, qy + s * dy
                ex, ey = jdx - dx, jdy - dy
                norm = math.hypot(ex, ey)
                proj.append((ex / norm, ey / norm, px, py))
            fail, new = _lp2(proj, radius, (-dy, dx), True)
            if fail >= len(proj):
                result = new  # otherwise float error: RVO2 keeps the current result
            distance = _det(dx, dy, qx - result[0], qy - result[1])
    return result


def reference_linear_program(
    lines: list[Line], max_speed: float, pref: tuple[float, float]
) -> tuple[float, float]:
    """RVO2's velocity choice for one agent: linearProgram2, then linearProgram3 if it fails.

    `lines` are (direction x, direction y, point x, point y) in RVO2's order.
    """
    fail, result = _lp2(lines, max_speed, pref, False)
    if fail < len(lines):
        result = _lp3(lines, fail, max_speed, result)
    return result


def crowd_statistics(
    positions: np.ndarray, goals: np.ndarray, dt: float, reach: float = 0.3, close: float = 0.6
) -> dict[str, float]:
    """The statistics that compare a crowd with CrowdNav's recordings.

    `positions` (cases, T, N, 2), `goals` (cases, N, 2). Returns the mean speed over all humans
    and steps, the share of humans within `reach` of their goal at some instant, the share of
    instants at which some pair is closer than `close` between centres (2 radii: touching
    bodies), and the smallest centre distance seen.
    """
    pos = np.asarray(positions, dtype=np.float64)
    n = pos.shape[2]
    speed = np.linalg.norm(np.diff(pos, axis=1), axis=-1) / dt
    to_goal = np.linalg.norm(pos - np.asarray(goals, dtype=np.float64)[:, None], axis=-1)
    i, j = np.triu_indices(n, 1)
    pair = np.linalg.norm(pos[:, :, i] - pos[:, :, j], axis=-1)  # (cases, T, pairs)
    nearest = pair.min(axis=-1)
    return {
        "mean_speed": float(speed.mean()),
        "goal_reach": float((to_goal <= reach).any(axis=1).mean()),
        "close_pair_share": float((nearest < close).mean()),
        "min_distance": float(nearest.min()),
    }


def deviation_statistics(positions: np.ndarray, reference: np.ndarray) -> dict[str, float]:
    """Distance between two replays of the same crowds (cases, T, N, 2), over every human and
    every instant after the start: mean, median, 90th percentile and maximum [m]."""
    dev = np.linalg.norm(
        np.asarray(positions, dtype=np.float64)[:, 1:] - np.asarray(reference, np.float64)[:, 1:],
        axis=-1,
    )
    return {
        "mean": float(dev.mean()),
        "median": float(np.median(dev)),
        "p90": float(np.percentile(dev, 90)),
        "max": float(dev.max()),
    }
