# sim_node as a real arm's driver would be: a 1 kHz wall-clock loop, physics finer than the
# command rate, torque ripple, friction, and positions from a quantised, noisy encoder with
# velocities differenced from them. Every option here is off by default (docs/sim_node.md).
#   ros2 run natosc_ros sim_node --ros-args --params-file config/real_arm.yaml -p arm:=...
# The friction values are single numbers, which sim_node applies to every joint, so the
# preset fits any arm; give one value per joint to override them.
sim:
  ros__parameters:
    step_mode: realtime
    time_step: 0.001           # [s]: 1 kHz, a torque-controlled arm's usual loop rate
    physics_substeps: 10       # pybullet steps of 0.1 ms per command (integrator error / 100)
    velocity_source: difference
    # 100 Hz, a tenth of the sample rate: it cuts the differenced velocity noise of this
    # encoder and noise from 0.071 to about 0.028 rad/s, and its 1.6 ms lag is 0.6 deg of
    # phase at the arms' oscillations of about 1 Hz.
    velocity_cutoff: 100.0     # [Hz]
    encoder_resolution: 2.0e-5  # [rad]: about 2^18 counts per turn
    position_noise: 5.0e-5     # [rad]
    effort_noise: 0.01         # [N.m]
    viscous_friction: [0.02]   # [N.m.s/rad], every joint
    coulomb_friction: [0.05]   # [N.m], every joint
    # command_delay stays 0: in realtime the loop's own latency is the delay.
# The identifier's side, for the same file: what it cannot measure before the first swing.
identifier:
  ros__parameters:
    strategy: poses
    poses_coulomb: 0.05        # [N.m]: the friction to size releases and gains for
    # A motor behind every joint: its rotor's inertia through the gearbox (the armature) is
    # on the mass matrix's diagonal, and the fit identifies it. pybullet has no armature, so
    # on it IA_j comes out about 0; MuJoCo (engine: mujoco) simulates one from the arm file.
    poses_armature: true
