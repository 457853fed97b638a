"""A move that takes over a swinging arm: the torque the model misses is measured and faded."""

from natosc_ros.controller import ControllerNode
from natosc_ros.core import find_config, load_arm
from natosc_ros.core.dynamics.model import ArmModel
from natosc_ros.core.dynamics.motion_peaks import motion_peaks
from natosc_ros.core.dynamics.takeover import fade, LONGEST_WAIT, missing_torque
import numpy as np
from physics import bar_inertia_about_joint, planar_holding_torque
import pinocchio as pin
import pytest
from rclpy.parameter import Parameter

#: The interface's period and the physics' substeps under it [s], [-].
DT, SUBSTEPS = 1e-3, 10


def swing_2dof(model, truth, disturbance, coulomb=0.0, seconds=0.6):
    """Swing the 2-DOF bars under a stiff law; the truth adds a torque and Coulomb friction."""
    truth = truth.model
    data = truth.createData()
    q, dq = np.array([0.3, -0.2]), np.zeros(2)
    t, qs, dqs, taus = [], [], [], []
    for k in range(int(seconds / DT)):
        tau = model.inverse_dynamics(q, dq, -400.0 * (q - np.array([0.1, 0.1])))
        t.append(k * DT), qs.append(q.copy()), dqs.append(dq.copy()), taus.append(tau)
        for _ in range(SUBSTEPS):
            friction = coulomb * np.tanh(dq / 0.01)
            ddq = pin.aba(truth, data, q, dq, tau - disturbance - friction)
            dq = dq + ddq * DT / SUBSTEPS
            q = q + dq * DT / SUBSTEPS
    return np.array(t), np.array(qs), np.array(dqs), np.array(taus)


def test_the_torque_a_swing_misses_is_its_disturbance_less_the_friction_modelled():
    """2-DOF bars at 400 1/s^2 with a 0.3 / -0.2 N.m push and 0.05 N.m Coulomb, modelled."""
    model = ArmModel(load_arm(find_config('arm_2dof.yaml')))
    disturbance = np.array([0.3, -0.2])
    t, q, dq, tau = swing_2dof(model, model, disturbance, coulomb=0.05, seconds=1.0)
    friction = 0.05 * np.tanh(dq / 0.01)
    missing = missing_torque(model, t, q, dq, tau, friction)
    # The swing's acceleration, up to 60 rad/s^2, is what the estimate must see through.
    assert np.abs(np.diff(dq[-50:], axis=0) / DT).max() > 20.0
    np.testing.assert_allclose(missing, disturbance, atol=0.02 * np.abs(disturbance).max())


def test_a_model_whose_inertias_are_15_percent_off_still_gets_most_of_the_push():
    """Rotational inertias 1.15 times the truth's: within 20 % of the push, over 40 ends."""
    truth = ArmModel(load_arm(find_config('arm_2dof.yaml')))
    theta = truth.prior.copy()
    links = theta[:20].reshape(-1, 10)
    links[:, 4:] *= 1.15
    model = ArmModel(truth.arm, theta=theta)
    disturbance = np.array([0.3, -0.2])
    t, q, dq, tau = swing_2dof(model, truth, disturbance, seconds=1.2)
    # Over about a period the model's inertia error times the swing's acceleration cancels;
    # over the last 50 ms it was off by more than the push.
    worst = max(np.abs(missing_torque(model, t[:end], q[:end], dq[:end], tau[:end])
                       - disturbance).max() for end in range(800, 1200, 10))
    assert worst <= 0.2 * np.abs(disturbance).max()


def test_too_few_states_give_no_estimate():
    """Four states in the window: no estimate rather than a guess."""
    model = ArmModel(load_arm(find_config('arm_1dof.yaml')))
    t = np.arange(4) * DT
    assert missing_torque(model, t, np.zeros((4, 1)), np.zeros((4, 1)), np.zeros((4, 1))) \
        is None


def test_the_feed_fades_from_all_to_nothing_without_a_step_in_its_rate():
    """The fade is 1 at the move's start, 0 at its end, flat at both."""
    assert fade(0.0) == 1.0 and fade(1.0) == 0.0 and fade(0.5) == pytest.approx(0.5)
    assert fade(1e-3) == pytest.approx(1.0, abs=1e-7)
    assert fade(1.0 - 1e-3) == pytest.approx(0.0, abs=1e-7)


def bar_run(controller, q, dq, seconds, start=0.0):
    """Step the textbook 1-DOF bar under the controller; give stamps and positions."""
    inertia = bar_inertia_about_joint(1.0, 0.25)
    t, qs = [], []
    for k in range(int(round(seconds / DT))):
        stamp = start + k * DT
        tau = controller.answer(stamp, np.array([q]), np.array([dq]))[0]
        t.append(stamp), qs.append([q])
        for _ in range(SUBSTEPS):
            holding = planar_holding_torque([q], [0.25], [1.0], [(0.125, 0.0)])[0]
            dq += (tau - holding) / inertia * DT / SUBSTEPS
            q += dq * DT / SUBSTEPS
    return np.array(t), np.array(qs), q, dq


def bar_controller(ros):
    """Give a controller swinging the 1-DOF bar about 1 rad, its gravity estimated at half."""
    return ros.add(ControllerNode(context=ros.context, parameter_overrides=[
        Parameter('arm', value='arm_1dof.yaml'), Parameter('mode', value='proportional'),
        Parameter('kp', value=400.0), Parameter('q0', value=[1.0]),
        Parameter('gravity_factors', value=[0.5]),
        Parameter('hold_kp', value=900.0), Parameter('hold_kv', value=60.0)]))


def test_a_move_asked_for_mid_swing_takes_over_where_the_swing_turns(ros):
    """The law runs on until the bar's velocity crosses zero; the move starts from rest."""
    controller = bar_controller(ros)
    _, _, q, dq = bar_run(controller, 1.2, 0.0, 0.5)
    assert abs(dq) > 0.5
    assert controller.set_parameters_atomically([
        Parameter('q0', value=[0.6]), Parameter('mode', value='move')]).successful
    t, qs, _, _ = bar_run(controller, q, dq, LONGEST_WAIT, start=controller._last_stamp + DT)
    velocity = np.gradient(qs[:, 0], t)
    turn = t[np.flatnonzero(np.diff(np.sign(velocity)))[0] + 1]
    assert controller._move_started == pytest.approx(turn, abs=2 * DT)
    assert abs(controller.move.start_velocity[0]) < 0.1


def test_a_move_taking_over_a_swing_its_model_half_misses_stays_within_its_acceleration(ros):
    """Gravity estimated at half: past the first 50 ms the move keeps its 2 rad/s^2."""
    controller = bar_controller(ros)
    _, _, q, dq = bar_run(controller, 1.2, 0.0, 0.5)
    assert controller.set_parameters_atomically([
        Parameter('q0', value=[0.6]), Parameter('mode', value='move')]).successful
    t, qs, _, _ = bar_run(controller, q, dq, LONGEST_WAIT + 2.0 * controller.move.duration,
                          start=controller._last_stamp + DT)
    started, duration = controller._move_started, controller.move.duration
    moving = t <= started + duration
    limits = controller.move_limits
    peaks = motion_peaks(t[moving], qs[moving], start=started)
    # Half the bar's gravity at 1 rad is 0.52 N.m: left to the PD, 25 rad/s^2 at the takeover
    # and an overshoot of e^-2 of it, 3.4 rad/s^2, after the first window.
    assert peaks.acceleration[0] <= 1.1 * limits.speed * limits.acceleration[0]
