"""The per-pedestrian work of a task step, compiled (numba): one call each instead of ~15 numpy ones.

- `step_geometry`: the swept clearance (`rewards.swept_clearance`) reduced to its minimum, the
  keep-left/right test (`rewards.convention_violated`) and the corridor arrivals, in one pass.
- `observe_pedestrians`: the robot-frame pedestrian rows of `SocialNavigation.observe`.

Each rounds exactly as the numpy code it replaces, so observations, rewards and trajectories are
bit-identical (tests/test_env_golden.py replays a recording of the numpy version). Two numpy
roundings are reproduced on purpose: `einsum`'s sums start from 0, and `rel @ rot` goes through
OpenBLAS, which sums the four products of each entry with one FMA each from a zero accumulator.
A single pedestrian row goes through BLAS's matrix-vector kernel instead, which rounds
differently: `SocialNavigation.observe` keeps numpy for it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from socnav_mj.crowd._orca_jit import fma

#: `step_geometry` convention codes (`rewards.CONVENTIONS`; "area" needs no pedestrian)
CONVENTION_CODES = {"none": 0, "area": 0, "keep_left": 1, "keep_right": 2}


@njit(cache=True)
def step_geometry(ped_start: np.ndarray, ped_end: np.ndarray, robot_start: np.ndarray,
                  robot_end: np.ndarray, radii_sum: float, convention: int, longitudinal: float,
                  lateral: float, goals: np.ndarray, arrive_tolerance: float,
                  arrived: np.ndarray, mocap: np.ndarray,
                  mocap_rows: np.ndarray) -> tuple[float, bool, int]:
    """(minimum swept clearance, keep-side convention broken, number of corridor arrivals).

    The clearance is `rewards.swept_clearance(...).min()`; the convention (1 keep-left, 2
    keep-right, 0 none) is `rewards.convention_violated` at `robot_end` against `ped_end`;
    `arrived[i]` is set where pedestrian i is within `arrive_tolerance` of its goal (pass a
    negative tolerance to skip it). NaN anywhere makes the clearance NaN, as numpy's min does.
    Pedestrian i's end position is also written to x, y of `mocap[mocap_rows[i]]` (MjData's
    mocap_pos, for rendering).
    """
    rsx, rsy = robot_start[0], robot_start[1]
    rex, rey = robot_end[0], robot_end[1]
    best = math.inf
    violated = False
    count = 0
    for i in range(ped_start.shape[0]):
        p0x = ped_start[i, 0] - rsx
        p0y = ped_start[i, 1] - rsy
        dx = (ped_end[i, 0] - rex) - p0x
        dy = (ped_end[i, 1] - rey) - p0y
        dd = (dx * dx + dy * dy) + 1e-12
        t = (p0x * dx + p0y * dy) / -dd
        if t == t:  # numpy's clip keeps NaN
            t = t if t > 0.0 else 0.0
            t = t if t < 1.0 else 1.0
        cx = p0x + t * dx
        cy = p0y + t * dy
        clearance = math.sqrt(cx * cx + cy * cy) - radii_sum
        if clearance != clearance:
            best = math.nan
        elif clearance < best:
            best = clearance
        mocap[mocap_rows[i], 0] = ped_end[i, 0]
        mocap[mocap_rows[i], 1] = ped_end[i, 1]
        rx = ped_end[i, 0] - rex
        ry = ped_end[i, 1] - rey
        if convention and abs(ry) <= longitudinal and abs(rx) <= lateral:
            if (convention == 2 and rx >= 0.0) or (convention == 1 and rx <= 0.0):
                violated = True
        if arrive_tolerance >= 0.0:
            gx = goals[i, 0] - ped_end[i, 0]
            gy = goals[i, 1] - ped_end[i, 1]
            hit = math.sqrt(gx * gx + gy * gy) <= arrive_tolerance
            arrived[i] = hit
            count += hit
    return best, violated, count


@njit(cache=True)
def observe_pedestrians(pos: np.ndarray, vel: np.ndarray, px: float, py: float, vx: float,
                        vy: float, c: float, s: float) -> np.ndarray:
    """(N, 4) float32 rows (position, velocity) relative to the robot, rotated into its frame
    by (cos, sin) of its yaw: `(concatenate(pos - p, vel - v) @ rot).astype(float32)` with
    `rot` the block-diagonal world-to-robot rotation, rounded as OpenBLAS computes it."""
    n = pos.shape[0]
    out = np.empty((n, 4), dtype=np.float32)
    ms = -s
    for i in range(n):
        r0 = pos[i, 0] - px
        r1 = pos[i, 1] - py
        r2 = vel[i, 0] - vx
        r3 = vel[i, 1] - vy
        # column j of rot: (c, s, 0, 0), (-s, c, 0, 0), (0, 0, c, s), (0, 0, -s, c)
        out[i, 0] = fma(r3, 0.0, fma(r2, 0.0, fma(r1, s, fma(r0, c, 0.0))))
        out[i, 1] = fma(r3, 0.0, fma(r2, 0.0, fma(r1, c, fma(r0, ms, 0.0))))
        out[i, 2] = fma(r3, s, fma(r2, c, fma(r1, 0.0, fma(r0, 0.0, 0.0))))
        out[i, 3] = fma(r3, c, fma(r2, ms, fma(r1, 0.0, fma(r0, 0.0, 0.0))))
    return out
