# A 2-DOF arm with unequal links: a long heavy upper arm with its centre of mass below the
# middle, a short light forearm with its centre of mass beyond the middle. sim_node simulates
# this file as the truth; the controller and the identifier start from
# arm_2dof_unequal_prior.yaml, which has the right lengths and the wrong masses.
name: arm_2dof_unequal
time_step: 0.01      # [s]
gravity: 9.81        # [m/s^2]
links:
  - length: 0.30       # [m]
    mass: 1.5          # [kg]
    com: [0.12, 0.0]   # along, across the link [m]; inertia: slender bar about the com
    effort_limit: 10.0  # [N.m]
  - length: 0.20       # [m]
    mass: 0.7          # [kg]
    com: [0.13, 0.0]   # [m]
    effort_limit: 10.0  # [N.m]
