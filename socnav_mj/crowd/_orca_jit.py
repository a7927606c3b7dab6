"""The whole ORCA step of `socnav_mj.crowd.orca` as one numba kernel (RVO2's loops, compiled).

The numpy solver in `orca.py` pays ~150 small array calls per step, which makes it several times
slower than navground's C++ world update. This kernel runs RVO2's own per-agent algorithm in
compiled code: neighbours (the `max_neighbors` nearest strictly within `neighbor_dist`, sorted by
distance as RVO2's kd-tree query keeps them), one ORCA half-plane per neighbour, then the
incremental linearProgram2 and, when it fails, linearProgram3 from where it stopped. The numpy
version stays the reference the tests compare against (equal to 1e-9 m/s).

`crowd_step_kernel` is the whole human step of a task's crowd in one call: CrowdNav's preferred
velocity, the ORCA solve and p += v dt. It rounds exactly as the numpy code it replaces
(`orca.preferred_velocities` and the integration in numpy), so a task's pedestrians move bit for
bit as before; `numpy_cabs` is numpy's own complex absolute value, which is not libm's `hypot`.

`cache=True` writes the compiled code next to this file (`__pycache__`); where that folder is
read-only (an installed package), numba falls back to its user cache folder
(`NUMBA_CACHE_DIR` or the platform's cache directory), so only the first process on a machine
pays the compile time.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

#: RVO2's `RVO_EPSILON` (also `orca.RVO_EPSILON`)
_EPS = 1e-5


@intrinsic
def fma(typingctx, x, y, z):
    """x * y + z with one rounding (LLVM's `llvm.fma.f64`: the FMA instruction, or libm's `fma`
    where the CPU has none). numpy's SIMD loops and OpenBLAS round this way on FMA machines."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.DoubleType(), [ir.DoubleType()] * 3)
        fn = builder.module.declare_intrinsic("llvm.fma", [ir.DoubleType()], fnty)
        return builder.call(fn, args)

    return sig, codegen


@njit(cache=True)
def numpy_cabs(x: float, y: float) -> float:
    """|x + iy| rounded as numpy's `absolute` of a complex128 array (its SIMD loop):
    max * sqrt(fma(min / max, min / max, 1)), which differs from `hypot` in the last bit for
    about a third of all inputs. Infinite and NaN parts are not handled (never met here)."""
    re = abs(x)
    im = abs(y)
    larger = re if re > im else im
    smaller = im if im < re else re
    ratio = 0.0 if larger == 0.0 else smaller / larger
    return math.sqrt(fma(ratio, ratio, 1.0)) * larger


@njit(cache=True)
def preferred_kernel(pos: np.ndarray, goals: np.ndarray, pref_speed: float) -> np.ndarray:
    """CrowdNav's preferred velocity (`orca.preferred_velocities`) for (N, 2) arrays."""
    n = pos.shape[0]
    out = np.empty((n, 2))
    for a in range(n):
        dx = goals[a, 0] - pos[a, 0]
        dy = goals[a, 1] - pos[a, 1]
        dist = math.hypot(dx, dy)
        if dist > pref_speed:
            s = pref_speed / max(dist, 1e-300)
            dx *= s
            dy *= s
        out[a, 0] = dx
        out[a, 1] = dy
    return out


@njit(cache=True)
def _lp1(lines: np.ndarray, no: int, radius: float, ox: float, oy: float,
         direction_opt: bool, res: np.ndarray) -> bool:
    """RVO2's linearProgram1 on line `no` against lines < no; writes `res`, False if empty."""
    dx, dy, qx, qy = lines[no, 0], lines[no, 1], lines[no, 2], lines[no, 3]
    dot = qx * dx + qy * dy
    disc = dot * dot + radius * radius - (qx * qx + qy * qy)
    if disc < 0.0:
        return False
    root = math.sqrt(disc)
    t_left = -dot - root
    t_right = -dot + root
    for i in range(no):
        idx, idy = lines[i, 0], lines[i, 1]
        den = dx * idy - dy * idx
        num = idx * (qy - lines[i, 3]) - idy * (qx - lines[i, 2])
        if abs(den) <= _EPS:
            if num < 0.0:
                return False
            continue
        t = num / den
        if den >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return False
    if direction_opt:
        t = t_right if ox * dx + oy * dy > 0.0 else t_left
    else:
        t = dx * (ox - qx) + dy * (oy - qy)
        t = min(max(t, t_left), t_right)
    res[0] = qx + t * dx
    res[1] = qy + t * dy
    return True


@njit(cache=True)
def _lp2(lines: np.ndarray, count: int, radius: float, ox: float, oy: float,
         direction_opt: bool, res: np.ndarray, tmp: np.ndarray) -> int:
    """RVO2's linearProgram2 over lines[:count]: index of the first failing line, or count."""
    if direction_opt:
        res[0] = ox * radius
        res[1] = oy * radius
    elif ox * ox + oy * oy > radius * radius:
        norm = math.hypot(ox, oy)
        res[0] = ox / norm * radius
        res[1] = oy / norm * radius
    else:
        res[0] = ox
        res[1] = oy
    for i in range(count):
        if lines[i, 0] * (lines[i, 3] - res[1]) - lines[i, 1] * (lines[i, 2] - res[0]) > 0.0:
            tmp[0] = res[0]
            tmp[1] = res[1]
            if not _lp1(lines, i, radius, ox, oy, direction_opt, res):
                res[0] = tmp[0]
                res[1] = tmp[1]
                return i
    return count


@njit(cache=True)
def _lp3(lines: np.ndarray, count: int, begin: int, radius: float, res: np.ndarray,
         proj: np.ndarray, tmp: np.ndarray, new: np.ndarray) -> None:
    """RVO2's linearProgram3 (no obstacle lines): least largest violation, in place on `res`."""
    distance = 0.0
    for i in range(begin, count):
        dx, dy, qx, qy = lines[i, 0], lines[i, 1], lines[i, 2], lines[i, 3]
        if dx * (qy - res[1]) - dy * (qx - res[0]) > distance:
            m = 0
            for j in range(i):
                jdx, jdy, jqx, jqy = lines[j, 0], lines[j, 1], lines[j, 2], lines[j, 3]
                det = dx * jdy - dy * jdx
                if abs(det) <= _EPS:
                    if dx * jdx + dy * jdy > 0.0:
                        continue
                    px = 0.5 * (qx + jqx)
                    py = 0.5 * (qy + jqy)
                else:
                    s = (jdx * (qy - jqy) - jdy * (qx - jqx)) / det
                    px = qx + s * dx
                    py = qy + s * dy
                ex = jdx - dx
                ey = jdy - dy
                norm = math.hypot(ex, ey)
                proj[m, 0] = ex / norm
                proj[m, 1] = ey / norm
                proj[m, 2] = px
                proj[m, 3] = py
                m += 1
            if _lp2(proj, m, radius, -dy, dx, True, new, tmp) >= m:
                res[0] = new[0]  # otherwise float error: RVO2 keeps the current result
                res[1] = new[1]
            distance = dx * (qy - res[1]) - dy * (qx - res[0])


@njit(cache=True)
def step_kernel(pos: np.ndarray, vel: np.ndarray, radii: np.ndarray, n: int, pref: np.ndarray,
                cap: float, neighbor_dist: float, max_neighbors: int, time_horizon: float,
                dt: float, infeasible: np.ndarray) -> np.ndarray:
    """New velocities (n, 2) of the first n of M sensed agents (pos, vel (M, 2); radii (M,),
    inflated as RVO2 sees them). Marks `infeasible[a]` where linearProgram2 failed."""
    m_all = pos.shape[0]
    k = min(max_neighbors, m_all - 1)
    out = np.empty((n, 2))
    lines = np.empty((max(k, 1), 4))
    proj = np.empty((max(k, 1), 4))
    nbr = np.empty(max(k, 1), dtype=np.int64)
    nbr_d2 = np.empty(max(k, 1))
    res = np.empty(2)
    tmp = np.empty(2)
    new = np.empty(2)
    range_sq0 = neighbor_dist * neighbor_dist
    inv_tau = 1.0 / time_horizon
    inv_dt = 1.0 / dt
    for a in range(n):
        ax, ay = pos[a, 0], pos[a, 1]
        # the k nearest others strictly within range, sorted by distance (insertion)
        count = 0
        range_sq = range_sq0
        for b in range(m_all):
            if b == a:
                continue
            rx = pos[b, 0] - ax
            ry = pos[b, 1] - ay
            d2 = rx * rx + ry * ry
            if not d2 < range_sq:
                continue
            if count < k:
                count += 1
            j = count - 1
            while j > 0 and d2 < nbr_d2[j - 1]:
                nbr_d2[j] = nbr_d2[j - 1]
                nbr[j] = nbr[j - 1]
                j -= 1
            nbr_d2[j] = d2
            nbr[j] = b
            if count == k:
                range_sq = nbr_d2[count - 1]
        vx, vy = vel[a, 0], vel[a, 1]
        for c in range(count):
            b = nbr[c]
            rx = pos[b, 0] - ax
            ry = pos[b, 1] - ay
            dist_sq = rx * rx + ry * ry
            ux = vx - vel[b, 0]
            uy = vy - vel[b, 1]
            cr = radii[a] + radii[b]
            cr_sq = cr * cr
            if dist_sq > cr_sq:
                wx = ux - inv_tau * rx
                wy = uy - inv_tau * ry
                w_len = math.hypot(wx, wy)
                if wx * rx + wy * ry < -cr * w_len:  # RVO2's cut-off circle test
                    uwx = wx / w_len
                    uwy = wy / w_len
                    ldx, ldy = uwy, -uwx
                    s = cr * inv_tau - w_len
                    px, py = s * uwx, s * uwy
                else:
                    leg = math.sqrt(dist_sq - cr_sq)
                    if rx * wy - ry * wx > 0.0:
                        ldx = (rx * leg - ry * cr) / dist_sq
                        ldy = (rx * cr + ry * leg) / dist_sq
                    else:
                        ldx = -(rx * leg + ry * cr) / dist_sq
                        ldy = -(-rx * cr + ry * leg) / dist_sq
                    dot2 = ux * ldx + uy * ldy
                    px = dot2 * ldx - ux
                    py = dot2 * ldy - uy
            else:  # overlapping discs: the cut-off circle of one time step
                wx = ux - inv_dt * rx
                wy = uy - inv_dt * ry
                w_len = math.hypot(wx, wy)
                if w_len > 0.0:
                    uwx = wx / w_len
                    uwy = wy / w_len
                else:  # coincident centres moving alike: the x axis rather than NaN
                    uwx = 1.0
                    uwy = 0.0
                ldx, ldy = uwy, -uwx
                s = cr * inv_dt - w_len
                px, py = s * uwx, s * uwy
            lines[c, 0] = ldx
            lines[c, 1] = ldy
            lines[c, 2] = vx + 0.5 * px
            lines[c, 3] = vy + 0.5 * py
        fail = _lp2(lines, count, cap, pref[a, 0], pref[a, 1], False, res, tmp)
        infeasible[a] = fail < count
        if fail < count:
            _lp3(lines, count, fail, cap, res, proj, tmp, new)
        out[a, 0] = res[0]
        out[a, 1] = res[1]
    return out


@njit(cache=True)
def crowd_step_kernel(pos: np.ndarray, vel: np.ndarray, goals: np.ndarray, robot: np.ndarray,
                      robot_radius: float, rvo_radius: float, pref_speed: float, cap: float,
                      neighbor_dist: float, max_neighbors: int, time_horizon: float,
                      dt: float, infeasible: np.ndarray) -> np.ndarray:
    """CrowdNav's human step for (N, 2) positions, velocities and goals, in one call.

    `robot` is (0, 4) for an invisible robot or (1, 4) (x, y, vx, vy) for a visible one, sensed
    at `robot_radius` (already inflated as RVO2 sees it). Returns (2, N, 2): the new positions
    and the new velocities (one array: each array returned to Python costs a boxing); marks
    `infeasible` (N,) as `step_kernel` does. Equal bit for bit to `orca.preferred_velocities`,
    then `step_kernel`, then `positions + velocities * dt` in numpy.
    """
    n = pos.shape[0]
    pref = np.empty((n, 2))
    for a in range(n):
        dx = goals[a, 0] - pos[a, 0]
        dy = goals[a, 1] - pos[a, 1]
        dist = numpy_cabs(dx, dy)
        if dist > pref_speed:  # numpy: delta * (pref_speed / max(dist, 1e-300)), complex x real
            scale = pref_speed / max(dist, 1e-300)
            dx = dx * scale
            dy = dy * scale
        pref[a, 0] = dx
        pref[a, 1] = dy
    m = n + robot.shape[0]
    all_pos = np.empty((m, 2))
    all_vel = np.empty((m, 2))
    radii = np.empty(m)
    for a in range(n):
        all_pos[a, 0] = pos[a, 0]
        all_pos[a, 1] = pos[a, 1]
        all_vel[a, 0] = vel[a, 0]
        all_vel[a, 1] = vel[a, 1]
        radii[a] = rvo_radius
    for r in range(robot.shape[0]):
        all_pos[n + r, 0] = robot[r, 0]
        all_pos[n + r, 1] = robot[r, 1]
        all_vel[n + r, 0] = robot[r, 2]
        all_vel[n + r, 1] = robot[r, 3]
        radii[n + r] = robot_radius
    new_vel = step_kernel(all_pos, all_vel, radii, n, pref, cap, neighbor_dist, max_neighbors,
                          time_horizon, dt, infeasible)
    out = np.empty((2, n, 2))
    for a in range(n):
        out[0, a, 0] = pos[a, 0] + new_vel[a, 0] * dt
        out[0, a, 1] = pos[a, 1] + new_vel[a, 1] * dt
        out[1, a, 0] = new_vel[a, 0]
        out[1, a, 1] = new_vel[a, 1]
    return out
