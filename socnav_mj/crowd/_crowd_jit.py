"""Compiled bookkeeping of the navground crowds (`pedestrians.Crowd`, models other than "orca").

`retarget_kernel` is the per-pedestrian part of `Crowd._retarget_near_goal` (CrowdNav's preferred
speed min(1, d)): one call finds the few pedestrians whose navground speed must change, so the
Python loop that follows touches only those. It computes exactly what the plain Python loop did
(same operations, same order), so the crowd moves bit for bit as before.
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
