# The prior of arm_3dof_unequal.yaml: right lengths, uniform bars, masses 10-20 % off.
name: arm_3dof_unequal
time_step: 0.01      # [s]
gravity: 9.81        # [m/s^2]
links:
  - {length: 0.35, mass: 1.6, com: [0.175, 0.0], effort_limit: 10.0}  # [m], [kg], [m], [N.m]
  - {length: 0.25, mass: 1.1, com: [0.125, 0.0], effort_limit: 10.0}
  - {length: 0.18, mass: 0.6, com: [0.09, 0.0], effort_limit: 10.0}
