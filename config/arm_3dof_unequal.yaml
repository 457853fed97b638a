# A 3-DOF arm with unequal links (the truth sim_node simulates); the controller and the
# identifier start from arm_3dof_unequal_prior.yaml.
name: arm_3dof_unequal
time_step: 0.01      # [s]
gravity: 9.81        # [m/s^2]
links:
  - {length: 0.35, mass: 1.8, com: [0.15, 0.0], effort_limit: 10.0}  # [m], [kg], [m], [N.m]
  - {length: 0.25, mass: 1.0, com: [0.14, 0.0], effort_limit: 10.0}
  - {length: 0.18, mass: 0.5, com: [0.07, 0.0], effort_limit: 10.0}
