# What a user believes about arm_2dof_offaxis.yaml before identifying it: the lengths from
# the drawing, the centres of mass on the links (across = 0) and 1-2 cm off along them, and
# masses 12-13 % off (1.40 against 1.6 kg, 0.85 against 0.75 kg).
name: arm_2dof_offaxis
time_step: 0.01      # [s]
gravity: 9.81        # [m/s^2]
links:
  - length: 0.32       # [m]
    mass: 1.4          # [kg]
    com: [0.16, 0.0]   # along, across the link [m]
    effort_limit: 10.0  # [N.m]
  - length: 0.22       # [m]
    mass: 0.85         # [kg]
    com: [0.11, 0.0]   # [m]
    effort_limit: 10.0  # [N.m]
