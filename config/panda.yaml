# The Franka Emika Panda (7 DOF), the truth sim_node simulates: panda.urdf, the inertials of
# Gaz et al. (RA-L 2019) with the fingers fixed and no geometry (scripts/make_arms.py writes
# it). The controller and the identifier start from panda_prior.yaml. The effort limits are
# the URDF's: 87 N.m on joints 1-4, 12 N.m on joints 5-7.
name: panda
urdf: panda.urdf     # relative to this file
time_step: 0.001     # [s]
gravity: 9.81        # [m/s^2]
# Where the arm waits before the first and after the last experiment: Franka's ready pose.
park: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]  # [rad]
# libfranka's published acceleration limits [rad/s^2] (the velocity limits are the URDF's):
# a robot stops with a reflex beyond them; moves use move_speed of them.
acceleration_limits: [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
