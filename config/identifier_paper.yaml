# Identifier parameters for the paper's procedure (section III-C, strategy: paper), started
# 5 % over instead of 10 % and with 10,000 inertia updates instead of 20,000, so that it takes
# minutes: scripts/identify.py --params config/identifier_paper.yaml --arm arm_2dof.yaml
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
