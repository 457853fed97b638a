"""natosc_ros: identify an arm's mass, centre of mass and inertia from natural oscillations."""
