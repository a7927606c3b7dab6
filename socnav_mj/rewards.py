"""Eq. (1) of the paper and the social-convention terms.

    r_t = -0.25                   if d_h < 0         (collision)
          (d_h - 0.2) * 0.125     else if d_h < 0.2  (discomfort)
          1                       else if d_g <= rho (goal reached)
          0                       otherwise

plus `convention_penalty` (-0.25) on every step that breaks the task's convention. d_h is the
minimum signed robot-pedestrian clearance over the step (swept, see `swept_clearance`), d_g the
robot-goal distance after the step and rho the robot radius.

The branch order is the paper's: a step that reaches the goal while closer than 0.2 m to a
pedestrian earns the discomfort term, not +1 (it still ends the episode as a success).

Conventions (world frame; the robot travels +y, so seen from above left is -x and right is +x):

- ``area``: broken when the robot's lateral position leaves the designated band, |x| > 2.5 m.
- ``keep_right`` / ``keep_left``: a pedestrian is *being passed* on a step when it is alongside
  the robot, |y_ped - y_robot| <= 1 m and |x_ped - x_robot| <= 2 m. Keep-right ("the robot
  navigates on the right side of the pedestrians") is broken on a step if any pedestrian being
  passed has x_ped >= x_robot, i.e. the robot is not strictly to its right; keep-left is the
  mirror image (x_ped <= x_robot). Oncoming and same-direction pedestrians count alike.
  (Writing the keep-right inequality the other way round would reward passing on the left; we
  follow the paper's words.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CONVENTIONS = ("none", "area", "keep_left", "keep_right")


@dataclass(frozen=True)
class RewardConfig:
    collision_penalty: float = -0.25
    discomfort_distance: float = 0.2
    discomfort_factor: float = 0.125  # CrowdNav's 0.5 x dt (0.25 s), as printed in eq. (1)
    success_reward: float = 1.0
    convention: str = "none"
    convention_penalty: float = -0.25
    area_half_width: float = 2.5
    passing_longitudinal: float = 1.0
    passing_lateral: float = 2.0

    def __post_init__(self) -> None:
        if self.convention not in CONVENTIONS:
            raise ValueError(
                f"unknown convention {self.convention!r}; choose one of {list(CONVENTIONS)}"
            )


def navigation_reward(cfg: RewardConfig, clearance: float, goal_distance: float, radius: float) -> float:
    """Eq. (1): the navigation part of the reward."""
    if clearance < 0.0:
        return cfg.collision_penalty
    if clearance < cfg.discomfort_distance:
        return (clearance - cfg.discomfort_distance) * cfg.discomfort_factor
    if goal_distance <= radius:
        return cfg.success_reward
    return 0.0


def convention_violated(
    cfg: RewardConfig,
    robot_position: np.ndarray,
    ped_positions: np.ndarray,
    ped_present: np.ndarray | None = None,
) -> bool:
    """Whether the robot breaks the task's convention at `robot_position` (world frame)."""
    if cfg.convention == "none":
        return False
    if cfg.convention == "area":
        return bool(abs(robot_position[0]) > cfg.area_half_width)
    rel = ped_positions - robot_position  # (N, 2), pedestrian minus robot
    passing = (np.abs(rel[:, 1]) <= cfg.passing_longitudinal) & (
        np.abs(rel[:, 0]) <= cfg.passing_lateral
    )
    if ped_present is not None:
        passing &= ped_present
    if cfg.convention == "keep_right":
        return bool(np.any(passing & (rel[:, 0] >= 0.0)))
    return bool(np.any(passing & (rel[:, 0] <= 0.0)))  # keep_left


def swept_clearance(
    robot_start: np.ndarray,
    robot_end: np.ndarray,
    ped_start: np.ndarray,
    ped_end: np.ndarray,
    radii_sum: float,
) -> np.ndarray:
    """Per-pedestrian minimum signed clearance over a step, CrowdNav's collision test.

    CrowdNav takes the closest distance from the robot to the segment the pedestrian sweeps in
    the robot's frame, assuming both move at constant velocity over the step. We do the same
    with the displacements both actually made during the step (the pedestrian's new velocity
    and the robot's achieved motion), not CrowdNav's stale previous human velocity.

    Args:
        robot_start, robot_end: (2,) robot positions at the start and end of the step.
        ped_start, ped_end: (N, 2) pedestrian positions at the start and end.
        radii_sum: robot radius + pedestrian radius.
    Returns:
        (N,) centre distance minimum over the step minus `radii_sum`.
    """
    p0 = ped_start - robot_start  # (N, 2) relative position at the start
    d = (ped_end - robot_end) - p0  # (N, 2) relative displacement
    dd = np.einsum("ij,ij->i", d, d) + 1e-12
    t = (np.einsum("ij,ij->i", p0, d) / -dd).clip(0.0, 1.0)  # closest-approach fraction
    closest = p0 + t[:, None] * d
    return np.sqrt(np.einsum("ij,ij->i", closest, closest)) - radii_sum
