"""
Run identification experiments in-process: pybullet arm, controller law, no ROS.

The same physics as the ROS rig in lockstep (each command answers the latest state and is
applied for one step), without the transport, so that a benchmark can run many arms,
conditions and methods in minutes. The strategies are the identifier's own core classes:
the pose strategy (:func:`identify_poses`) and the paper's common-factor searches
(:func:`identify_paper`).
"""

from dataclasses import dataclass, fields, MISSING
import math
from pathlib import Path
import time
from typing import Optional

from natosc_ros.core import ArmDescription, default_initial_positions, find_config, NatoscError
from natosc_ros.core.dynamics.control import control_torque, ControlConfig
from natosc_ros.core.dynamics.model import ArmModel, Factors
from natosc_ros.core.identification.experiments import (Record, stands_still, STILL_EVERY,
                                                        STILL_WINDOW)
from natosc_ros.core.identification.stage import PoseStage
from natosc_ros.core.identification.strategy import PoseSettings
from natosc_ros.core.paper.stage import paper_search, PaperStage
from natosc_ros.core.results.files import identified_parameters
from natosc_ros.core.stages import drive, Run, StageFailed
import numpy as np
from sim_node.world import ArmWorld, WorldOptions
import yaml


class DirectRig:
    """A simulated arm (the truth) and a controller that knows only the prior."""

    def __init__(self, truth: ArmDescription, prior: ArmDescription,
                 options: WorldOptions = WorldOptions()):
        """
        Build the world and the controller's model.

        :param truth: The arm pybullet simulates.
        :param prior: The arm the controller and the strategies believe in.
        :param options: Noise and friction of the simulated arm.
        """
        self.world = ArmWorld(truth, options=options)
        self.model = ArmModel(prior)
        self.limits = np.array(prior.effort_limits, dtype=float)
        self.simulated = 0.0
        self.experiments = 0

    def execute(self, run: Run) -> Record:
        """
        Place the arm at rest at a run's start, release it into the run's law, record it.

        :param run: A run of any strategy's stage.
        :return: The record; ``fell`` if a free joint left ``fall_limit`` of ``fall_center``.
        """
        self.model.update(None, Factors(run.gravity_factors, run.inertia_factors))
        hold_kp, hold_kv = run.hold_gains or (0.0, 0.0)
        config = ControlConfig(mode=run.mode, kp=run.kp, kv=run.kv, hold_kp=hold_kp,
                               hold_kv=hold_kv, q0=np.array(run.q0), free=run.free,
                               fall_limit=run.fall_limit, coulomb=run.coulomb_compensation,
                               coulomb_velocity=run.coulomb_velocity)
        state = self.world.reset(run.start)
        t, q, dq, effort = [state.time], [state.position], [state.velocity], [state.effort]
        fell = False
        window = int(round(STILL_WINDOW / self.world.time_step))
        for _ in range(int(round(run.seconds / self.world.time_step))):
            tau = control_torque(self.model, config, state.position, state.velocity, run.q0,
                                 self.limits)
            state = self.world.step(tau)
            t.append(state.time)
            q.append(state.position)
            dq.append(state.velocity)
            effort.append(state.effort)
            if np.any(np.abs(state.position - run.fall_center)[run.free] > run.fall_limit):
                fell = True
                break
            # As the identifier's recorder: a record ends once stiction holds the arm.
            if run.still > 0.0 and t[-1] - t[0] >= 2.0 * STILL_WINDOW and \
                    len(t) % STILL_EVERY == 0 and stands_still(
                        np.array(q[-1 - window:])[:, run.free], run.still):
                break
        self.simulated += t[-1] - t[0]
        self.experiments += 1
        return run.record(np.array(t), q, dq, fell, effort=effort)

    def close(self) -> None:
        """Disconnect pybullet."""
        self.world.close()


def identify_poses(truth: ArmDescription, prior: ArmDescription,
                   options: WorldOptions = WorldOptions(),
                   settings: Optional[PoseSettings] = None) -> dict:
    """
    Run the pose strategy on a direct rig: plan, release and record each pose, fit.

    :param truth: The simulated arm.
    :param prior: What the controller believes.
    :param options: Noise and friction.
    :param settings: The strategy's settings; default ones.
    :return: identification, experiments, simulated_seconds, wall_seconds (of which
        plan_seconds and fit_seconds), strategy.
    """
    wall = time.monotonic()
    rig = DirectRig(truth, prior, options)
    stage = PoseStage(prior, settings or PoseSettings())
    marks = []

    def execute(run: Run) -> Record:
        # The loop's own clock: planning ends at the first run, the fit starts after the last.
        marks.append(time.monotonic())
        record = rig.execute(run)
        marks.append(time.monotonic())
        return record

    try:
        summary = drive(stage, execute)
    finally:
        rig.close()
    end = time.monotonic()
    return {'identification': stage.identification, 'experiments': rig.experiments,
            'simulated_seconds': rig.simulated, 'wall_seconds': end - wall,
            'plan_seconds': marks[0] - wall, 'fit_seconds': end - marks[-1],
            'strategy': stage.strategy, 'summary': summary}


#: The identifier's parameter file of the paper strategy (config/).
PAPER_FILE = 'identifier_paper.yaml'


@dataclass(frozen=True)
class PaperSettings:
    """
    The paper strategy's parameters, named as the identifier node declares them.

    :ivar gravity_start: First gravity factor [-].
    :ivar gravity_coarse_step: Coarse gravity step [-].
    :ivar gravity_fine_step: Fine gravity step [-].
    :ivar gravity_updates: Updates recorded per gravity experiment.
    :ivar inertia_start: First inertia factor [-].
    :ivar inertia_step: Inertia step [-].
    :ivar inertia_updates: Updates recorded per inertia experiment.
    :ivar kp: Gain of the inertia stage [1/s^2].
    :ivar fall_limit: Excursion of any joint from the centre that is a fall [rad].
    :ivar still_tolerance: Motion below this is standing still [rad].
    """

    gravity_start: float
    gravity_coarse_step: float
    gravity_fine_step: float
    gravity_updates: int
    inertia_start: float
    inertia_step: float
    inertia_updates: int
    kp: float
    fall_limit: float
    # The paper file leaves it to the node's default (identifier_parameters.declare).
    still_tolerance: float = 1e-5


def paper_settings(path: Optional[str | Path] = None) -> PaperSettings:
    """
    Read the paper strategy's parameters from an identifier parameter file.

    :param path: A ROS 2 parameter file with ``identifier: ros__parameters:``; default:
        :data:`PAPER_FILE`.
    :return: The settings (a parameter the file does not set keeps the field's default).
    :raises NatoscError: If the file cannot be read, or a parameter is missing, not a
        number or not > 0.
    """
    path = Path(find_config(PAPER_FILE) if path is None else path)
    try:
        parameters = yaml.safe_load(path.read_text())['identifier']['ros__parameters']
    except (OSError, yaml.YAMLError, KeyError, TypeError) as err:
        raise NatoscError(f'{path}: no identifier parameters ({err})') from None
    values = {}
    for item in fields(PaperSettings):
        if item.name not in parameters:
            if item.default is MISSING:
                raise NatoscError(f'{path}: {item.name} is not set')
            continue
        try:
            value = item.type(parameters[item.name])
        except (TypeError, ValueError):
            value = math.nan
        if not (math.isfinite(value) and value > 0):
            raise NatoscError(f'{path}: {item.name} must be a number > 0, '
                              f'got {parameters[item.name]!r}')
        values[item.name] = value
    return PaperSettings(**values)


def paper_base_parameters(prior: ArmDescription, gravity: float,
                          inertia: float) -> dict:
    """
    Convert the paper strategy's common factors into base parameters.

    The conversion is the identifier's ``identified.yaml`` (:func:`identified_parameters`):
    each link's lumped first moment of the prior is scaled by the gravity factor ``fm`` and
    its lumped second moment by the inertia factor ``fi``, so on the planar bars
    ``MZR_k = fm MZR_k(prior)`` [kg.m] and ``ZZR_k = fi ZZR_k(prior)`` [kg.m^2] (``MXR_k``
    likewise, zero on them).

    It assumes that the truth is the prior with all first moments off by one ratio and all
    second moments by another. Where the prior is off by different ratios per link, no
    common factor fits: each link's error is then the distance of its own ratio from the
    common one. It also gives the controller's coupling terms to gravity alone: the
    controller scales the whole inertial force, ``A~ = fi A(fm)``, so its ``L_k MZR_i``
    terms in ``A~`` carry ``fi fm``, where the identified file carries ``fm``.

    :param prior: The arm the controller believed in (the factors scale its values).
    :param gravity: Identified common gravity factor [-].
    :param inertia: Identified common inertia factor [-].
    :return: Base parameter name (``MZR_k``, ``MXR_k``, ``ZZR_k``) to value.
    """
    n = prior.dof
    parameters = identified_parameters(prior, Factors(np.full(n, gravity),
                                                      np.full(n, inertia)))
    return dict(parameters['base_parameters'])


def identify_paper(truth: ArmDescription, prior: ArmDescription,
                   options: WorldOptions = WorldOptions(),
                   settings: Optional[PaperSettings] = None) -> dict:
    """
    Run the paper strategy's two stages on a direct rig, as the identifier node does.

    Every release is the identifier's default displacement (+-15 deg alternating) at rest,
    around a centre of zeros; the measure is joint 1's oscillation, and any joint beyond
    ``fall_limit`` is a fall. The gravity stage runs with inertia factors 1, the inertia
    stage with the gravity stage's factor (:func:`paper_base_parameters` converts them).

    :param truth: The simulated arm.
    :param prior: What the controller believes.
    :param options: Noise and friction.
    :param settings: The strategy's parameters; default: those of :data:`PAPER_FILE`.
    :return: base (name -> value; None if a stage failed), factors (gravity, inertia [-];
        None where not found), fell_at (highest gravity factor that fell [-], or None),
        failure (why a stage found no factor, or ''), experiments, simulated_seconds,
        wall_seconds, summary.
    """
    wall = time.monotonic()
    settings = settings or paper_settings()
    rig = DirectRig(truth, prior, options)
    n = prior.dof
    start, center = default_initial_positions(n), np.zeros(n)
    gravity = inertia = fell_at = None
    failure, summary = '', []

    def stage(name, gravity_factors):
        search = paper_search(name, settings.kp, settings.gravity_start,
                              settings.gravity_coarse_step, settings.gravity_fine_step,
                              settings.inertia_start, settings.inertia_step)
        updates = settings.gravity_updates if name == 'gravity' else settings.inertia_updates
        return PaperStage(prior, name, search, updates * prior.time_step, settings.kp,
                          gravity_factors, np.ones(n), start, center, settings.fall_limit,
                          settings.still_tolerance)

    try:
        first = stage('gravity', np.ones(n))
        summary.append(drive(first, rig.execute))
        gravity, fell_at = float(first.gravity_factors[0]), first.fell_at
        second = stage('inertia', first.gravity_factors)
        summary.append(drive(second, rig.execute))
        inertia = float(second.inertia_factors[0])
    except StageFailed as err:
        # Finding no factor is a result of the method, not a fault of the bench.
        failure = f'{"inertia" if gravity is not None else "gravity"}: {err}'
        fell_at = first.fell_at
    finally:
        rig.close()
    base = None if failure else paper_base_parameters(prior, gravity, inertia)
    return {'base': base, 'factors': (gravity, inertia), 'fell_at': fell_at,
            'failure': failure, 'experiments': rig.experiments,
            'simulated_seconds': rig.simulated, 'wall_seconds': time.monotonic() - wall,
            'summary': summary}
