# The prior of iiwa.yaml: iiwa_prior.urdf, pybullet_data's kuka_iiwa/model.urdf without its
# geometry (scripts/make_arms.py), as a user would take it from the vendor's model.
name: iiwa
urdf: iiwa_prior.urdf  # relative to this file
time_step: 0.001     # [s]
gravity: 9.81        # [m/s^2]
# The URDF gives 300 N.m on every joint; these are the LBR iiwa 14 R820's rated maxima.
effort_limits: [320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0]  # [N.m]
