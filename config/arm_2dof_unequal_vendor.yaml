# What a robot's firmware might believe about arm_2dof_unequal.yaml: its own gravity model,
# neither the truth nor the prior (masses 27 and 36 % off the truth, centres of mass 4 cm
# off). sim_node adds its gravity to every command under command_interface:
# gravity_compensated (config/franka_like.yaml); the identifier can be told it
# (vendor_model) or not.
name: arm_2dof_unequal
time_step: 0.01      # [s]
gravity: 9.81        # [m/s^2]
links:
  - length: 0.30       # [m]
    mass: 1.1          # [kg]
    com: [0.16, 0.01]  # [m]
    effort_limit: 10.0  # [N.m]
  - length: 0.20       # [m]
    mass: 0.95         # [kg]
    com: [0.09, 0.0]   # [m]
    effort_limit: 10.0  # [N.m]
