"""The pose strategy's rig for the tests: a pybullet arm run in lockstep, and the goals."""

import dataclasses

from natosc_ros.core import find_config, load_arm
from natosc_ros.core.dynamics.control import control_torque
from natosc_ros.core.dynamics.model import ArmModel, Factors
from natosc_ros.core.identification.experiments import PoseExperiment, Record
from natosc_ros.core.identification.strategy import PoseSettings, PoseStrategy
import numpy as np
from physics import planar_bar_base_parameters
from sim_node.world import ArmWorld, WorldOptions
import yaml


def run_on(world: ArmWorld, model: ArmModel, experiment: PoseExperiment) -> Record:
    """Release the simulated arm at rest and record the law's free swing, in lockstep."""
    model.update(None, Factors.ones(model.dof))
    config = experiment.config()
    limits = np.array(world.effort_limits)
    state = world.reset(experiment.start)
    t, q, dq, effort = [state.time], [state.position], [state.velocity], [state.effort]
    fell = False
    for _ in range(int(round(experiment.duration / world.time_step))):
        tau = control_torque(model, config, state.position, state.velocity, experiment.q0,
                             limits)
        state = world.step(tau)
        t.append(state.time)
        q.append(state.position)
        dq.append(state.velocity)
        effort.append(state.effort)
        if np.any(np.abs(state.position - experiment.q0) > experiment.fall_limit):
            fell = True
            break
    return Record(experiment, np.array(t) - t[0], q, dq, fell=fell, effort=effort)


def identify(truth_name: str, prior_name: str, options: WorldOptions = WorldOptions(),
             settings: PoseSettings = PoseSettings(), engine=ArmWorld, **truth_keys):
    """Run the pose strategy's protocol on an engine (pybullet); give the strategy, result."""
    # A 1 kHz interface, as a torque-controlled arm's, and physics ten times finer than it.
    truth = dataclasses.replace(load_arm(find_config(truth_name)), time_step=0.001,
                                **truth_keys)
    prior = dataclasses.replace(load_arm(find_config(prior_name)), time_step=0.001)
    options = dataclasses.replace(options, physics_substeps=10)
    strategy = PoseStrategy(prior, settings)
    model = ArmModel(prior)
    with engine(truth, options=options) as world:
        while (experiment := strategy.propose()) is not None:
            strategy.tell(run_on(world, model, experiment))
    return strategy, strategy.result()


def planar_truth(arm_name: str) -> dict:
    """Compute the planar base parameters from the arm file's bar values, by hand."""
    return planar_bar_base_parameters(yaml.safe_load(find_config(arm_name).read_text())['links'])


def assert_planar_goals(values: dict, truth: dict, first: float, second: float,
                        context: str = '') -> None:
    """Assert MZR, MXR within ``first`` (MXR of max |MZR|) and ZZR within ``second``."""
    largest = max(abs(v) for k, v in truth.items() if k.startswith('MZR'))
    errors = {}
    for name, value in truth.items():
        scale = max(abs(value), largest) if name.startswith('MXR') else abs(value)
        errors[name] = (values[name] - value) / scale
    # Every error in the message: a miss at the goal's edge reads apart from a broken run.
    table = ', '.join(f'{name} {error:+.2e}' for name, error in errors.items())
    for name, error in errors.items():
        bound = second if name.startswith('ZZR') else first
        assert abs(error) <= bound, f'{name}: {table}{context}'


def assert_sensitivities(strategy: PoseStrategy, experiment: PoseExperiment) -> None:
    """Assert the replay's dq/d(x, start) of a 3-joint experiment equal finite differences."""
    loop = strategy.loop
    nb = len(strategy.base.names)
    x = strategy.x_prior.copy()
    x[nb:] = 0.05
    # A moving start keeps the smooth Coulomb model off its steep middle, where finite
    # differences, not the sensitivities, lose their accuracy; two steps of delay.
    full = np.concatenate([x, experiment.start, [0.1, -0.2, 0.3]])
    options = {'delay': 2, 'applied': np.full((2, 3), 0.1)}

    def run(values, sensitivity=False):
        loop.set_candidate(values[:nb])
        start = values[len(x):]
        return loop.run(experiment, start[:3], start[3:], 100, 0.01, values[nb:len(x)],
                        sensitivity=sensitivity, start_sensitivity=sensitivity, **options)

    exact = run(full, sensitivity=True)
    for i in range(len(full)):
        h = 1e-6 * max(abs(full[i]), 1e-2)
        shifted = full.copy()
        shifted[i] += h
        np.testing.assert_allclose((run(shifted).q - exact.q) / h, exact.sensitivity[:, :, i],
                                   atol=1e-4 * np.abs(exact.sensitivity[:, :, i]).max() + 1e-9)
