# A 3-DOF arm with unequal links whose centres of mass lie 2-3.5 cm across the links, with
# alternating sides (-x, +x, -x). sim_node simulates this file as the truth; the controller
# and the identifier start from arm_3dof_offaxis_prior.yaml. Joint 1 may hold up to
# 11.4 N.m (all links horizontal), hence its 20 N.m limit.
name: arm_3dof_offaxis
time_step: 0.01      # [s]
gravity: 9.81        # [m/s^2]
links:  # length [m], mass [kg], com along and across the link [m], effort limit [N.m]
  - {length: 0.36, mass: 1.9, com: [0.16, -0.035], effort_limit: 20.0}
  - {length: 0.26, mass: 1.1, com: [0.12, 0.025], effort_limit: 10.0}
  - {length: 0.17, mass: 0.45, com: [0.08, -0.02], effort_limit: 10.0}
