"""
Run identification experiments in-process: pybullet arm, controller law, no ROS.

The same physics as the ROS rig in lockstep (each command answers the latest state and is
applied for one step), without the transport, so that a benchmark can run many arms,
conditions and methods in minutes. The strategies are the identifier's own core classes.
"""

import math
import time
from typing import Optional

from natosc_ros.core import ArmDescription
from natosc_ros.core.control import control_torque
from natosc_ros.core.model import ArmModel, Factors
from natosc_ros.core.model_strategy import Experiment, ModelIdentification, ModelSettings
import numpy as np
from sim_node.world import ArmWorld, WorldOptions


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

    def run(self, experiment: Experiment, fall_limit: float = 1.0):
        """
        Place the arm at the release, run the experiment, record every state.

        :param experiment: What to run.
        :param fall_limit: Excursion of the free joint that ends it as a fall [rad].
        :return: (t [s], q [rad], dq [rad/s], fell).
        """
        self.model.update(None, Factors(experiment.gravity_factors,
                                        experiment.inertia_factors))
        config = experiment.config(fall_limit)
        state = self.world.reset(experiment.start)
        t, q, dq = [state.time], [state.position], [state.velocity]
        fell = False
        for _ in range(experiment.updates):
            tau = control_torque(self.model, config, state.position, state.velocity,
                                 experiment.center, self.limits)
            state = self.world.step(tau)
            t.append(state.time)
            q.append(state.position)
            dq.append(state.velocity)
            if abs(state.position[experiment.joint] - experiment.center[experiment.joint]) \
                    > fall_limit:
                fell = True
                break
        self.simulated += t[-1] - t[0]
        self.experiments += 1
        return np.array(t), np.array(q), np.array(dq), fell

    def close(self) -> None:
        """Disconnect pybullet."""
        self.world.close()


def identify_model(truth: ArmDescription, prior: ArmDescription,
                   options: WorldOptions = WorldOptions(),
                   settings: Optional[ModelSettings] = None) -> dict:
    """
    Run the model strategy's two stages on a direct rig.

    :param truth: The simulated arm.
    :param prior: What the controller believes.
    :param options: Noise and friction.
    :param settings: The strategy's settings; default ones.
    :return: base (name -> value), experiments, simulated_seconds, wall_seconds, summary.
    """
    wall = time.monotonic()
    rig = DirectRig(truth, prior, options)
    displacement = np.array([math.radians(15.0) * (-1) ** k for k in range(prior.dof)])
    strategy = ModelIdentification(prior, displacement, np.zeros(prior.dof),
                                   settings or ModelSettings())
    summary = []
    try:
        for stage in ('gravity', 'inertia'):
            while (experiment := strategy.propose(stage)) is not None:
                strategy.tell(experiment, *rig.run(experiment))
            summary.append(strategy.finish(stage))
    finally:
        rig.close()
    return {'base': strategy.base_values(), 'experiments': rig.experiments,
            'simulated_seconds': rig.simulated, 'wall_seconds': time.monotonic() - wall,
            'summary': summary, 'strategy': strategy}
