"""A planned move on a joint with Coulomb friction, on the pybullet arm (no ROS)."""

from natosc_ros.core import find_config, load_arm
from natosc_ros.core.dynamics.control import (control_torque, ControlConfig,
                                              coulomb_compensation, friction_dwell)
from natosc_ros.core.dynamics.model import ArmModel
from natosc_ros.core.dynamics.motion_peaks import motion_peaks, WINDOW
from natosc_ros.core.dynamics.moves import move_limits, plan_move
import numpy as np
import pytest
from sim_node.driver import WorldOptions
from sim_node.world import ArmWorld

#: The placement hold's natural frequency (the identifier's ``placement_omega``) [rad/s].
OMEGA = 30.0
#: The simulated joints' Coulomb friction [N.m]: 4 rad/s^2 over the light link's inertia.
FRICTION = 0.05
#: Where the arm is held first, then moved from [rad]: there the prior's gravity error
#: stands the light link 13 mrad above its target angle, its friction loaded against a
#: move to smaller angles.
POSE = np.array([0.9, -0.4])


def measured_peak(compensate: bool, travel: float) -> tuple:
    """
    Hold the unequal 2-DOF arm, then move its light link; give its peak and its bound.

    The bound is the move speed times the acceleration limit, which the plan keeps within
    with a margin for the tracking [rad/s^2].

    The controller's model is the prior (10-25 % off), as on the first placements.
    """
    truth = load_arm(find_config('arm_2dof_unequal.yaml'))
    prior = load_arm(find_config('arm_2dof_unequal_prior.yaml'))
    world = ArmWorld(truth, 0.001, WorldOptions(coulomb_friction=[FRICTION],
                                                physics_substeps=10))
    model = ArmModel(prior)
    limits = move_limits(prior, np.full(2, -np.pi), np.full(2, np.pi))
    effort = np.asarray(prior.effort_limits, dtype=float)
    coulomb = np.full(2, FRICTION) if compensate else None
    hold = ControlConfig('hold', 0.0, 0.0, OMEGA ** 2, 2.0 * OMEGA, POSE, np.ones(2, bool),
                         1.0)
    state = world.reset(POSE)
    t, q = [], []
    try:
        for _ in range(600):
            state = world.step(control_torque(model, hold, state.position, state.velocity,
                                              POSE, effort))
        goal = POSE + np.array([0.0, travel])
        move = plan_move(POSE, goal, limits, dwell=friction_dwell(coulomb, OMEGA ** 2))
        config = ControlConfig('move', 0.0, 0.0, OMEGA ** 2, 2.0 * OMEGA, goal,
                               np.ones(2, bool), 1.0, coulomb)
        start = state.time
        while state.time < start + move.duration + 0.2:
            elapsed = state.time - start
            compensation = coulomb_compensation(config, state.velocity,
                                                move.friction_share(elapsed, 0.05))
            state = world.step(control_torque(model, config, state.position, state.velocity,
                                              goal, effort, compensation=compensation,
                                              reference=move.at(elapsed)))
            t.append(state.time)
            q.append(state.position)
    finally:
        world.close()
    # From the move's first state: the hold before it was at rest.
    peaks = motion_peaks(np.array(t), np.array(q), start=start - WINDOW)
    return peaks.acceleration[1], limits.speed * limits.acceleration[1]


@pytest.mark.parametrize('travel', [-0.06, -0.3])
def test_an_uncompensated_light_link_sticks_then_catches_up_harder_than_planned(travel):
    """Its friction loaded against the way, the link breaks away late, past speed x limit."""
    peak, limit = measured_peak(False, travel)
    assert peak > limit


@pytest.mark.parametrize('travel', [0.06, -0.06, 0.3, -0.3])
def test_a_compensated_move_keeps_the_light_link_within_the_move_speed(travel):
    """Its friction brought in while the reference rests, it peaks within speed x limit."""
    peak, limit = measured_peak(True, travel)
    assert peak <= limit
