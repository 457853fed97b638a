"""
The gravity a robot adds to every command, estimated from its measured joint torques.

A gravity compensated robot whose model the user cannot give still shows it where its joint
torque sensors report what the motors applied: each measured torque is the command plus what
the robot added over that step, its gravity model ``g_v(q)`` and any constant offset. The
commands are the controller's law, known exactly from the measured states a fixed number of
steps earlier (the loop's delay), so over the records the difference is ``g_v`` along the
arm's path. That is linear in the masses and first moments of the robot's model: a least
squares fit gives it, and the delay is the shift that fits best. With it the fit replays the
arm as under a known vendor model, and identifies the arm's own parameters.
"""

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from .experiments import PoseExperiment, Record
from ..dynamics.base import link_scales
from ..dynamics.control import control_torque
from ..dynamics.interface import TorqueInterface
from ..dynamics.model import ArmModel, build_model, joint_torque_regressor, link_parameters
from ..exceptions import NatoscError

#: Every how many samples a record's torques enter the fit: its gravity changes slowly.
STRIDE = 4

#: Below this share of the efforts, what the robot added is nothing: its efforts are the
#: commands it was sent, which cannot tell its gravity.
ECHO_SHARE = 1e-3


@dataclass(frozen=True)
class VendorEstimate:
    """
    What a gravity compensated robot adds to every command, as its measured torques tell.

    :ivar parameters: Link parameters whose gravity is the robot's (11 per joint; only the
        masses and first moments are estimated, the rest is the prior's).
    :ivar offset: The constant torque it adds beside its gravity, per joint [N.m].
    :ivar delay: The loop's delay the fit found [steps].
    :ivar rms: The torques' rms misfit [N.m].
    :ivar scale: The rms of what the robot added [N.m].
    """

    parameters: np.ndarray
    offset: np.ndarray
    delay: int
    rms: float
    scale: float

    def interface(self, assumed: TorqueInterface) -> TorqueInterface:
        """
        Give the robot's interface with this estimate of its gravity.

        :param assumed: The interface the controller ran with (the prior for the robot's
            model).
        :return: The interface whose gravity is the estimate's.
        """
        return assumed.with_parameters(self.parameters, self.offset)


def estimate_vendor_gravity(controller: ArmModel, limits: np.ndarray,
                            records: Sequence[Record], assumed: TorqueInterface, most: int
                            ) -> Optional[VendorEstimate]:
    """
    Fit the gravity a robot adds to the commands, and the loop's delay, to measured torques.

    :param controller: The controller's model (the law's estimate).
    :param limits: Effort limits [N.m].
    :param records: The records (pose experiments; their efforts measured joint torques).
    :param assumed: The interface the controller sent its commands through (its gravity
        the prior's, standing in for the robot's).
    :param most: Longest delay to look for [steps].
    :return: The estimate; None if no record has efforts.
    :raises NatoscError: If the efforts are the commands themselves: they cannot tell what
        the robot adds.
    """
    usable = [r for r in records if r.effort is not None
              and isinstance(r.experiment, PoseExperiment) and len(r.t) > most + 2]
    if not usable:
        return None
    model = build_model(assumed.vendor)
    data = model.createData()
    prior = link_parameters(model)
    scales = link_scales(model)
    n = model.nv
    rows, targets, priors, efforts = [], [], [], []
    for record in usable:
        experiment = record.experiment
        config = experiment.config()
        commands = np.array([assumed.command(control_torque(
            controller, config, q, dq, experiment.q0, limits), q)
            for q, dq in zip(record.q, record.dq)])
        q = record.q
        # The effort of sample i + 1 is the torque of step i: the command of sample i - d
        # plus what the robot added as the arm went from sample i to i + 1.
        steps = np.arange(most, len(q) - 1, STRIDE)
        zeros = np.zeros(n)
        for i in steps:
            # The prior's gravity, and its change with the masses and first moments.
            regressor = joint_torque_regressor(model, data, 0.5 * (q[i] + q[i + 1]), zeros,
                                               zeros)
            rows.append(np.hstack([regressor * scales, np.eye(n)]))
            priors.append(regressor @ prior)
            targets.append((record.effort[i + 1] - commands[i - np.arange(most + 1)]).T)
            efforts.append(record.effort[i + 1])
    a, added = np.vstack(rows), np.vstack(targets)
    prior_gravity = np.concatenate(priors)[:, None]
    solution, *_ = np.linalg.lstsq(a, added - prior_gravity, rcond=1e-10)
    misfit = np.sqrt(np.mean((a @ solution + prior_gravity - added) ** 2, axis=0))
    delay = int(np.argmin(misfit))
    scale = float(np.sqrt(np.mean(added[:, delay] ** 2)))
    if scale <= ECHO_SHARE * float(np.sqrt(np.mean(np.square(efforts)))):
        raise NatoscError(
            "the arm's efforts are the commands it was sent, not measured joint torques: "
            "they cannot tell the gravity the robot adds. Give vendor_model, the robot's own "
            'model, to every node')
    x = solution[:, delay]
    parameters = prior + scales * x[:-n]
    masses = parameters[:10 * n:10]
    if np.any(masses <= 0.0):
        # Its gravity needs the centres of mass, which a massless link has none of.
        joint = model.names[1 + int(np.argmin(masses))]
        raise NatoscError(f'the measured torques give the robot a model whose link of {joint} '
                          f'has no mass ({masses.min():.3g} kg): they do not tell its gravity; '
                          'give vendor_model')
    return VendorEstimate(parameters=parameters, offset=x[-n:].copy(), delay=delay,
                          rms=float(misfit[delay]), scale=scale)
