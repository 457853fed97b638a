# The prior of arm_3dof_offaxis.yaml: right lengths, centres of mass on the links (across = 0)
# and 0.5-2 cm off along them, masses 10-16 % off (1.7, 0.95, 0.52 against 1.9, 1.1, 0.45 kg).
name: arm_3dof_offaxis
time_step: 0.01      # [s]
gravity: 9.81        # [m/s^2]
links:  # length [m], mass [kg], com along and across the link [m], effort limit [N.m]
  - {length: 0.36, mass: 1.7, com: [0.18, 0.0], effort_limit: 20.0}
  - {length: 0.26, mass: 0.95, com: [0.13, 0.0], effort_limit: 10.0}
  - {length: 0.17, mass: 0.52, com: [0.085, 0.0], effort_limit: 10.0}
