# Identifier parameters of `make identify`: the model strategy (the node's default), two
# experiments per stage with every joint free. The values are the node's defaults, written
# out to show what can be tuned, except settle_updates (default 300): 50 updates of the hold
# suffice where /sim/reset then places the arm exactly.
identifier:
  ros__parameters:
    strategy: model
    model_layout: all_free            # every joint free, 2 experiments per stage (or one_free)
    model_gravity_omega: [4.0, 5.7]   # target omega of the two gravity experiments [rad/s]
    model_inertia_omega: [4.0, 5.7]   # target omega of the two inertia experiments [rad/s]
    model_periods: 1.5                # periods recorded per experiment
    model_prior_uncertainty: 0.25     # the first gravity factor stays 25 % over the prior
    model_hold_kp: 100.0              # gain of the held joints [1/s^2]
    model_hold_kv: 8.0                # damping of the held joints [1/s]
    settle_updates: 50                # the placement hold before /sim/reset (default 300)
    fall_limit: 1.0                   # [rad]
