# What a user believes about arm_2dof_unequal.yaml before identifying it: the lengths from
# the drawing, uniform bars (centre of mass in the middle) and masses 13-14 % off. The base
# parameters are 10-25 % off (MZR_1 0.435 against 0.390, ZZR_2 0.0107 against 0.0142).
name: arm_2dof_unequal
time_step: 0.01      # [s]
gravity: 9.81        # [m/s^2]
links:
  - length: 0.30       # [m]
    mass: 1.3          # [kg]
    com: [0.15, 0.0]   # [m]
    effort_limit: 10.0  # [N.m]
  - length: 0.20       # [m]
    mass: 0.8          # [kg]
    com: [0.10, 0.0]   # [m]
    effort_limit: 10.0  # [N.m]
