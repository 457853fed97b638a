# sim_node as a Franka arm (FR3, Panda) behind franka_ros2's effort interface, for the
# controller and the identifier as they would run on one:
# - 1 kHz (libfranka's loop; the robot stops after 20 missed packets);
# - the effort command is the torque WITHOUT gravity: the robot adds the gravity of its own
#   model (vendor_model, which you give: the nominal URDF, not the truth) at every cycle;
# - joint_states.effort is tau_J, the link-side torque sensors' measurement;
# - the real-arm effects of config/real_arm.yaml (substeps, encoder, noise, friction).
# Every node takes the same command_interface and vendor_model, or the identifier refuses to
# start a run:
#   ros2 run natosc_ros sim_node --ros-args --params-file config/franka_like.yaml \
#     -p arm:=panda.yaml -p vendor_model:=panda_prior.yaml
#   ros2 run natosc_ros controller --ros-args --params-file config/franka_like.yaml \
#     -p arm:=panda_prior.yaml -p vendor_model:=panda_prior.yaml
# (and the identifier the same way).
sim:
  ros__parameters:
    step_mode: realtime
    time_step: 0.001           # [s]: 1 kHz
    physics_substeps: 10       # physics steps of 0.1 ms per command
    command_interface: gravity_compensated
    effort_state: measured     # tau_J: the joint torque sensors
    velocity_source: difference
    velocity_cutoff: 100.0     # [Hz]: the differenced velocities' low-pass, as real_arm.yaml
    encoder_resolution: 2.0e-5  # [rad]: about 2^18 counts per turn
    position_noise: 5.0e-5     # [rad]
    effort_noise: 0.01         # [N.m]
    viscous_friction: [0.02]   # [N.m.s/rad], every joint
    coulomb_friction: [0.05]   # [N.m], every joint
controller:
  ros__parameters:
    command_interface: gravity_compensated
identifier:
  ros__parameters:
    command_interface: gravity_compensated
    strategy: poses
    poses_coulomb: 0.05        # [N.m]: the friction to size releases and gains for
    poses_armature: true       # a motor behind every joint (see config/real_arm.yaml)
