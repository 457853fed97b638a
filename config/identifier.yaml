# Identifier parameters of `make identify` and `scripts/identify.py` (any arm, planar or URDF):
# the pose strategy, the node's default. Natural oscillations about planned poses under the
# proportional law, every base parameter fitted to the records. The values are the node's
# defaults, written out to show what can be tuned, except settle_updates (default 300).
identifier:
  ros__parameters:
    strategy: poses
    poses_experiments: 8              # experiments in the plan
    poses_duration: 3.0               # length of each record [s]
    poses_omega: 6.283185307179586    # natural frequency of the law, kp = omega^2 [rad/s]
    poses_amplitude: 0.05             # release displacement of the lightest joint [rad]
    poses_margin: 0.25                # share of each joint's range kept free at both ends
    poses_prior_uncertainty: 0.3      # relative error the prior may have
    poses_seed: 0                     # seed of the candidate poses
    settle_updates: 100               # the placement hold before /sim/reset (default 300)
    fall_limit: 1.0                   # [rad]
