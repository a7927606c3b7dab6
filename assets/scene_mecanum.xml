<!-- Scene for the wheel-level mecanum rover: the arena plus the rover.

     timestep 0.005 s: 50 substeps per 0.25 s control step (0.25 / 0.005 is an integer, as
     dm_control requires). The roller contacts are the stiff part: solref 0.01 = 2 x timestep is
     the stiffest MuJoCo accepts without clamping it. implicitfast integrates the wheel velocity
     servos and joint damping implicitly; the sparse Jacobian is 2.4x faster than dense for the
     ~57-dof rover; elliptic cones with impratio 10 keep the rollers from creeping sideways.

     Solver: MuJoCo's default Newton. PGS (dynamics profile fast_solver, `[model] solver = "PGS"`)
     is 1.2-1.5x cheaper per mj_step and 1.3-1.5x per env step here and tracks as well (to 0.01 %),
     but moves the rover by ~0.6 mm per control step, centimetres after a few seconds and, in closed
     loop, sometimes to another outcome (1 of 30 episodes); every committed mecanum result was made
     with Newton, so Newton stays (measurements: assets/README.md, "Constraint solver";
     benchmarks/results/mecanum_solver.json). -->
<mujoco model="socnav mecanum scene">
  <option timestep="0.005" integrator="implicitfast" jacobian="sparse" cone="elliptic"
          impratio="10" gravity="0 0 -9.81"/>
  <include file="arena.xml"/>
  <include file="mecanum.xml"/>
</mujoco>
