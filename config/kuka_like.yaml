# sim_node as a KUKA LBR (iiwa, Med) behind FRI in joint impedance mode, for the controller
# and the identifier as they would run on one:
# - 500 Hz (FRI's 2 ms send period; it runs at 1-5 ms);
# - the torque command is added to the robot's own gravity compensation (vendor_model, which
#   you give: the nominal URDF, not the truth). The impedance mode's position command and
#   spring are left out: the controller's law is the only other torque, as with zero
#   stiffness;
# - joint_states.effort is the measured joint torque (the LBR's torque sensors);
# - the real-arm effects of config/real_arm.yaml (substeps, encoder, noise, friction).
# Every node takes the same command_interface and vendor_model:
#   ros2 run natosc_ros sim_node --ros-args --params-file config/kuka_like.yaml \
#     -p arm:=iiwa.yaml -p vendor_model:=iiwa_prior.yaml
sim:
  ros__parameters:
    step_mode: realtime
    time_step: 0.002           # [s]: 500 Hz
    physics_substeps: 20       # physics steps of 0.1 ms per command
    command_interface: gravity_compensated
    effort_state: measured     # the joint torque sensors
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
