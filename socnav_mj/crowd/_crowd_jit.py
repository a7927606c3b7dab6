"""Compiled bookkeeping of the crowds: navground's re-targeting, CrowdNav's placement test and
the corridor's entry test.

`retarget_kernel` is the per-pedestrian part of `Crowd._retarget_near_goal` (CrowdNav's preferred
speed min(1, d)): one call finds the few pedestrians whose navground speed must change, so the
Python loop that follows touches only those. It computes exactly what the plain Python loop did
(same operations, same order), so the crowd moves bit for bit as before.

`first_clear_kernel` is the distance test of `scenarios._crowdnav_place` (CrowdNav's rejection
rule for layout "crowdnav"), and `clear_of_kernel` the corridor re-entry's gap test, each the
same arithmetic as the numpy expression it replaced.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def retarget_kernel(positions: np.ndarray, goals: np.ndarray, speeds: np.ndarray,
                    slowed: np.ndarray, v_pref: float, resolution: float) -> np.ndarray:
    """Indices of the pedestrians whose target speed changes; updates `speeds` and `slowed`.

    Within 1 m of its goal a pedestrian's wanted speed is d * v_pref, written to `speeds[i]`
    when it moved by more than `resolution` from the last one written (NaN counts as moved); a
    slowed pedestrian beyond 1 m goes back to v_pref (`speeds[i]` NaN).
    """
    n = positions.shape[0]
    changed = np.empty(n, dtype=np.int64)
    count = 0
    for i in range(n):
        dx = goals[i, 0] - positions[i, 0]
        dy = goals[i, 1] - positions[i, 1]
        d2 = dx * dx + dy * dy
        if d2 < 1.0:
            wanted = math.sqrt(d2) * v_pref
            if not abs(wanted - speeds[i]) <= resolution:  # also true while speeds[i] is NaN
                speeds[i] = wanted
                changed[count] = i
                count += 1
            slowed[i] = True
        elif slowed[i]:
            speeds[i] = math.nan
            slowed[i] = False
            changed[count] = i
            count += 1
    return changed[:count]


@njit(cache=True)
def first_clear_kernel(cand: np.ndarray, taken: np.ndarray, min_dist: np.ndarray) -> int:
    """Index of the first candidate (K, 2) whose distance to every `taken` point (M, 2) is not
    below that point's `min_dist` (M,), or -1: `scenarios._crowdnav_place`'s test, computed as
    numpy did (sqrt(dx * dx + dy * dy) < min_dist), one candidate at a time."""
    for k in range(cand.shape[0]):
        clear = True
        for j in range(taken.shape[0]):
            dx = cand[k, 0] - taken[j, 0]
            dy = cand[k, 1] - taken[j, 1]
            if math.sqrt(dx * dx + dy * dy) < min_dist[j]:
                clear = False
                break
        if clear:
            return k
    return -1


@njit(cache=True)
def clear_of_kernel(points: np.ndarray, x: float, y: float, gap: float) -> bool:
    """Whether (x, y) is at least `gap` from every point (M, 2): the corridor entry test,
    `np.min(np.linalg.norm(points - (x, y), axis=1)) >= gap` computed the same way."""
    nearest = math.inf
    for j in range(points.shape[0]):
        dx = points[j, 0] - x
        dy = points[j, 1] - y
        d = math.sqrt(dx * dx + dy * dy)
        if d < nearest:
            nearest = d
    return nearest >= gap
