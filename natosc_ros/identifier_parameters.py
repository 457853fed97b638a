"""
The identifier's parameters: declared once, with descriptors, and read into settings.

The node declares them all at start-up (:func:`declare`); the pose strategy gets frozen
settings built from them (:func:`pose_settings`), so no strategy reads a ROS parameter
itself.
"""

import math
from typing import Any, Callable, Mapping, Optional

from rclpy.node import Node
from rclpy.parameter import Parameter

from .core import NatoscError
from .core.dynamics.interface import TorqueInterface
from .core.identification.fit import FitSettings
from .core.identification.planning import PlanSettings
from .core.identification.strategy import PoseSettings
from .node_tools import describe

#: The strategies the identifier runs.
STRATEGIES = ('poses', 'paper')

#: How the pose strategy brings the arm to each release.
PLACEMENTS = ('move', 'reset')


def declare(node: Node) -> None:
    """
    Declare every identifier parameter on a node.

    :param node: The identifier node.
    """
    d = node.declare_parameter
    d('arm', 'arm_2dof.yaml', describe("Arm description (as the controller's)"))
    d('strategy', 'poses', describe(
        'poses: any serial arm, planar or URDF: oscillations about planned poses, every base '
        'parameter fitted (default); paper: the common-factor search of the paper, section '
        'III-C (its Tables I-VI)'))
    d('poses_experiments', 8, describe('poses: experiments in the plan', False))
    d('poses_duration', 3.0, describe(
        'poses: length of each record, which ends sooner once friction holds the arm still '
        '[s]', False, 0.1, 600.0))
    d('poses_omega', 2.0 * math.pi, describe(
        'poses: natural frequency of the law, kp = omega^2 (raised where gravity needs) '
        '[rad/s]', False, 0.1, 100.0))
    d('poses_amplitude', 0.05, describe(
        'poses: release displacement of the lightest joint [rad]', False, 1e-3, 0.5))
    d('poses_margin', 0.25, describe(
        "poses: share of each joint's range kept free at both ends [-]", False, 0.0,
        0.45))
    d('poses_prior_uncertainty', 0.3, describe(
        "poses: relative error the prior's parameters may have [-]", False, 0.01, 0.95))
    d('poses_seed', 0, describe('poses: seed of the candidate poses', False))
    d('poses_coulomb', 0.0, describe(
        'poses: Coulomb friction the arm may have on any joint; releases and gains are '
        'sized so that it does not stop a swing, and the fit starts from it [N.m]', False,
        0.0, 100.0))
    d('poses_coulomb_compensation', False, describe(
        'poses: the law compensates poses_coulomb on every joint, poses_coulomb '
        'tanh(dq / 0.05 rad/s) from the measured velocities, and releases need a pull of 3 '
        'Coulomb frictions, not 25 (gentler laws on light links); false: only if no plan '
        'without it is admissible', False))
    d('poses_delay', 0, describe(
        'poses: steps the interface is expected to act late by, which the planned swings '
        'are predicted with (the fit measures the delay from the records), 0-100 [steps]',
        False))
    d('poses_lag_damping', False, describe(
        'poses: the law damps with kv = kp (poses_delay + 1/2) dt from the measured '
        'velocities, which cancels the energy a late command pumps into a swing (slow '
        'interfaces: 100 Hz)', False))
    d('poses_armature', False, describe(
        "poses: identify each joint's armature, the rotor's inertia through the gearbox on "
        "the mass matrix's diagonal, as a base parameter (one that acts only with a link's "
        "inertia is merged into it); false: the arm file's armature is known [kg.m^2]",
        False))
    d('poses_offsets', False, describe(
        "poses: identify each joint's torque offset, which the drive adds to every command (a "
        "torque sensor's or a current-to-torque model's error), beside the friction; the "
        'controller subtracts it once loaded from the result [N.m]', False))
    d('poses_validation', 1, describe(
        'poses: validation experiments, at poses of their own among the fitted ones: their '
        'records are not fitted but predicted by the identified model and by the prior '
        '(identified.yaml validation); 0: none', False))
    d('poses_placement', 'move', describe(
        "poses: move: the controller's planned move to each release, and the release once "
        "the arm has settled there, as on a real arm; reset: the simulator's ~/reset puts "
        'the arm at each release (a shortcut: a real arm has none)', False))
    d('placement_omega', 30.0, describe(
        'poses: natural frequency of the hold that moves and places the arm, hold_kp = '
        'omega^2, hold_kv = 2 omega: its steady error and friction dead band shrink as '
        '1/omega^2 [rad/s]', False, 1.0, 200.0))
    d('settle_timeout', 5.0, describe(
        'poses: a move whose arm has not settled at the release this long after the move '
        "ended fails the call, naming the joint [s of the arm's time]", False, 0.1, 600.0))
    d('command_interface', 'full', describe(
        "What the arm adds to a command, as the controller's and sim_node's parameter of the "
        'name (checked before the arm moves): full, nothing; gravity_compensated, '
        "vendor_model's gravity torque"))
    d('vendor_model', '', describe(
        'gravity_compensated: the arm file of the model the robot compensates gravity with '
        "(its joints the arm's); the identification is of the arm itself"))
    d('controller', 'controller', describe('Name of the controller node'))
    d('sim_node', 'sim', describe(
        'Name of the simulator node (its ~/reset places the arm exactly); empty on a '
        "real arm: the controller's hold places it"))
    d('displacement', Parameter.Type.DOUBLE_ARRAY, describe(
        'Initial displacement [rad]; unset: +-15 deg alternating'))
    d('center', Parameter.Type.DOUBLE_ARRAY, describe(
        'Oscillation centre, the gravity-neutral pose [rad]; unset: zeros (upright)'))
    d('gravity_factors', Parameter.Type.DOUBLE_ARRAY, describe(
        'Gravity factors the inertia stage uses until the gravity stage has run; unset: 1'))
    d('settle_updates', 300, describe(
        "Updates the hold gets to place the arm before the simulator's reset (paper, and "
        'poses_placement reset)', False))
    d('gravity_updates', 5000, describe('Updates recorded per gravity experiment', False))
    d('inertia_updates', 20000, describe('Updates recorded per inertia experiment', False))
    d('kp', 1.25, describe('Gain of the inertia stage [1/s^2]', False, 1e-3, 1e4))
    d('gravity_start', 1.10, describe('First gravity factor [-]', False, 0.5, 2.0))
    d('gravity_coarse_step', 0.01, describe('Coarse gravity step [-]', False, 1e-5, 0.5))
    d('gravity_fine_step', 0.001, describe('Fine gravity step [-]', False, 1e-6, 0.5))
    d('inertia_start', 1.10, describe('First inertia factor [-]', False, 0.5, 2.0))
    d('inertia_step', 0.01, describe('Inertia step [-]', False, 1e-5, 0.5))
    # 1 rad, not the controller's 0.5: released at +-15 deg, the 3-DOF bars' coupled modes
    # swing the last joint to 0.53 rad without falling.
    d('fall_limit', 1.0, describe('Excursion from the centre that is a fall [rad]', False,
                                  1e-3, 10.0))
    d('still_tolerance', 1e-5, describe(
        'Motion below this is standing still [rad]', False, 0.0, 1.0))
    d('sweep_stage', 'gravity', describe('Stage of ~/sweep: gravity or inertia', False))
    d('sweep_factors', Parameter.Type.DOUBLE_ARRAY, describe(
        'Common factors ~/sweep runs, in order', False))
    d('results_dir', 'results', describe('Folder of the result folders', False))
    d('state_timeout', 5.0, describe(
        'A stage fails when no joint state came for this long [s]', False, 0.1, 600.0))
    d('plots', True, describe('Write PNG plots at the end of a stage', False))


def array(node: Node, name: str, overrides: Optional[Mapping[str, Any]] = None) -> list:
    """
    Read an array parameter declared without a default.

    :param node: The node.
    :param name: The parameter.
    :param overrides: Values about to be set, which win over the node's.
    :return: Its values; empty when unset.
    """
    if overrides and name in overrides:
        return list(overrides[name] or [])
    # Arrays are declared typed without a default (an empty list would type as bytes).
    return list(node.get_parameter_or(name, Parameter(name, value=None)).value or [])


def _reader(node: Node, overrides: Optional[Mapping[str, Any]]) -> Callable[[str], Any]:
    def value(name: str) -> Any:
        if overrides and name in overrides:
            return overrides[name]
        return node.get_parameter(name).value
    return value


def pose_settings(node: Node, overrides: Optional[Mapping[str, Any]] = None,
                  interface: Optional[TorqueInterface] = None) -> PoseSettings:
    """
    Build the pose strategy's settings from the node's parameters.

    :param node: The identifier node.
    :param overrides: Values about to be set, which win over the node's.
    :param interface: What the arm adds to every command (:func:`.node_tools.torque_interface`);
        None: nothing.
    :return: The settings (not yet validated).
    """
    p = _reader(node, overrides)
    plan = PlanSettings(
        experiments=p('poses_experiments'), duration=p('poses_duration'),
        omega=p('poses_omega'), amplitude=p('poses_amplitude'), margin=p('poses_margin'),
        prior_uncertainty=p('poses_prior_uncertainty'), seed=p('poses_seed'),
        fall_limit=p('fall_limit'), coulomb=p('poses_coulomb'),
        friction_amplitude=0.25 * p('fall_limit'),
        compensate=p('poses_coulomb_compensation'), delay=p('poses_delay'),
        lag_damping=p('poses_lag_damping'))
    return PoseSettings(plan=plan, fit=FitSettings(
        prior_uncertainty=p('poses_prior_uncertainty')), armature=p('poses_armature'),
        offsets=p('poses_offsets'), validation=p('poses_validation'), interface=interface)


def validate(node: Node, overrides: Optional[Mapping[str, Any]] = None) -> None:
    """
    Check the parameters a call builds its settings from.

    :param node: The identifier node.
    :param overrides: Values about to be set, which win over the node's.
    :raises NatoscError: Naming the first setting that is wrong and why.
    """
    strategy = _reader(node, overrides)('strategy')
    if strategy not in STRATEGIES:
        raise NatoscError(f'strategy must be one of {STRATEGIES}, got {strategy!r}')
    placement = _reader(node, overrides)('poses_placement')
    if placement not in PLACEMENTS:
        raise NatoscError(f'poses_placement must be one of {PLACEMENTS}, got {placement!r}')
    settings = pose_settings(node, overrides)
    if not 0 <= settings.validation <= 10:
        raise NatoscError(f'poses_validation must be 0-10 experiments, got '
                          f'{settings.validation}')
    settings.plan.validated()
