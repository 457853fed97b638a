# The KUKA LBR iiwa (7 DOF, 14 R820 kinematics), the truth sim_node simulates: iiwa.urdf,
# pybullet_data's model with its masses 10-20 % heavier, its centres of mass moved by 10-20 %
# and its principal moments 10-20 % off either way (scripts/make_arms.py). The controller and
# the identifier start from iiwa_prior.yaml.
name: iiwa
urdf: iiwa.urdf      # relative to this file
time_step: 0.001     # [s]
gravity: 9.81        # [m/s^2]
# The URDF gives 300 N.m on every joint; these are the LBR iiwa 14 R820's rated maxima.
effort_limits: [320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0]  # [N.m]
# The URDF says 10 rad/s on every joint; KUKA's data sheet of the LBR iiwa 14 R820 says
# 85, 85, 100, 75, 130, 135, 135 deg/s.
velocity_limits: [1.48, 1.48, 1.75, 1.31, 2.27, 2.36, 2.36]  # [rad/s]
