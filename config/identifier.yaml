# Identifier parameters of `make identify`: the paper's procedure (section III-C), started
# 5 % over instead of 10 % and with 10,000 inertia updates instead of 20,000, so that the main
# job takes minutes. The node's own defaults are the paper's (1.10, 5,000 and 20,000).
identifier:
  ros__parameters:
    strategy: paper
    gravity_start: 1.05          # [-]
    gravity_coarse_step: 0.01    # [-]
    gravity_fine_step: 0.001     # [-]
    gravity_updates: 5000
    inertia_start: 1.05          # [-]
    inertia_step: 0.01           # [-]
    inertia_updates: 10000
    kp: 1.25                     # [1/s^2]
    settle_updates: 300
    fall_limit: 1.0              # [rad]
