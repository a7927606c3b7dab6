"""Hardware in the loop: adapt a policy on a real (or stand-in) mecanum base among virtual pedestrians.

- `link`: the one interface between the learner's side and a base (`BaseLink`), and the values that
  cross it; `dds` speaks it over ROS 2's wire protocol (Cyclone DDS, no ROS install needed) and
  `sim.InProcessLink` without any middleware (tests, users without DDS).
- `standin`: a separate process that plays the base: the MuJoCo rover in real time or time-scaled.
- `env`: the HITL task (virtual crowd, robot state from odometry, safety) as a gymnasium env;
  `safety` the stops it makes, `area` the task frame in odom and the allowed floor, `settings`
  the values of baselines/hitl.toml.
- `recording`: every episode in MCAP, for Foxglove, RViz2 or `ros2 bag play`; `live` the same
  scene live in Foxglove over its WebSocket protocol (`hitl adapt --live`), without ROS.
- `cli`: `socnav-mj hitl standin` and `socnav-mj hitl adapt` (docs/hitl.md).

Everything here needs the `hitl` extra except `link`, the in-process base and the env on it.
"""
