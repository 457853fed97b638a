"""
Identification of any serial arm from natural oscillations about planned poses.

One job per module: the experiments (:mod:`.experiments`), the closed loop replayed on a
candidate arm with its sensitivities (:mod:`.replay`), pose and gain planning
(:mod:`.planning`), the fit (:mod:`.fit`), physical consistency (:mod:`.consistency`), the
identified URDF (:mod:`.urdf_export`), pose-based errors (:mod:`.metrics`), the report
(:mod:`.report`) and the strategy that drives them through ``propose`` / ``tell`` /
``result`` (:mod:`.strategy`).
"""
