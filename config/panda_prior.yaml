# The prior of panda.yaml: panda_prior.urdf, the same arm with every link mass 15 % high,
# every centre of mass 1-2 cm off and every inertia about it 15 % high (scripts/make_arms.py).
name: panda
urdf: panda_prior.urdf  # relative to this file
time_step: 0.001     # [s]
gravity: 9.81        # [m/s^2]
# Where the arm waits before the first and after the last experiment: Franka's ready pose.
park: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]  # [rad]
# libfranka's published acceleration limits [rad/s^2] (the velocity limits are the URDF's):
# a robot stops with a reflex beyond them; moves use move_speed of them.
acceleration_limits: [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
