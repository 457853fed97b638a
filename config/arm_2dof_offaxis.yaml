# A 2-DOF arm whose centres of mass lie off the links: 3 cm to +x on the long heavy upper arm,
# 2.5 cm to -x on the short light forearm (across the link, in the plane of motion), as on a
# bar with a motor or a cable run bolted to one side. The MXR base parameters are then
# nonzero and the upright pose is no longer the balance point. sim_node simulates this file
# as the truth; the controller and the identifier start from arm_2dof_offaxis_prior.yaml.
name: arm_2dof_offaxis
time_step: 0.01      # [s]
gravity: 9.81        # [m/s^2]
links:
  - length: 0.32       # [m]
    mass: 1.6          # [kg]
    com: [0.14, 0.03]  # along, across the link [m]; inertia: slender bar about the com
    effort_limit: 10.0  # [N.m]
  - length: 0.22       # [m]
    mass: 0.75         # [kg]
    com: [0.12, -0.025]  # [m]
    effort_limit: 10.0  # [N.m]
