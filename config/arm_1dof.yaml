# The paper's 1-DOF arm (section IV, Fig. 4): slender bars of 1 kg and 0.25 m, q = 0 upright.
# Time step, length and mass are read off Tables I-VI (see DESIGN.md section 7).
name: arm_1dof
time_step: 0.01      # [s]
gravity: 9.81        # [m/s^2]
links:
  - length: 0.25       # [m]
    mass: 1.0          # [kg]
    com: [0.125, 0.0]  # along, across the link [m]; inertia: slender bar by default
    effort_limit: 10.0  # [N.m]
