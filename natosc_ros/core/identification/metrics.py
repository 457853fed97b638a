"""
Pose-based errors of a link parameter set: how wrong its gravity and mass matrix are.

An estimate is judged by what the controller does with it, not by its parameters: many link
parameter sets (all with the same base parameters) give the same dynamics, and the user
cares about ``g(q)`` and ``A(q)`` over the poses the arm will take. :func:`pose_errors`
therefore evaluates both sets on the full model at random poses within the joint limits
(:func:`sample_poses`) and reports relative errors; it never goes through base parameters,
so it also checks them.
"""

from dataclasses import dataclass
import math
from typing import Dict, Optional, Tuple

import numpy as np
import pinocchio as pin

from ..dynamics.model import set_link_parameters

# A pose where the true gravity torque is this small relative to the largest one holds the
# arm balanced; a relative gravity error means nothing there.
_BALANCED = 1e-9


@dataclass(frozen=True)
class PoseErrors:
    """
    Relative errors of an estimated arm against the true one over a set of poses.

    :ivar gravity: RMS over poses of ``|g_est(q) - g_true(q)| / |g_true(q)|`` [-].
    :ivar mass_matrix: RMS over poses of ``|A_est(q) - A_true(q)|_F / |A_true(q)|_F`` [-].
    :ivar gravity_worst: Largest gravity error of one pose [-].
    :ivar mass_matrix_worst: Largest mass matrix error of one pose [-].
    :ivar poses: Number of poses evaluated.
    """

    gravity: float
    mass_matrix: float
    gravity_worst: float
    mass_matrix_worst: float
    poses: int

    def summary(self) -> str:
        """
        Say the errors in one line.

        :return: E.g. ``gravity 3.1 % rms (7.9 % worst), mass matrix ... over 200 poses``.
        """
        return (f'gravity {100.0 * self.gravity:.3g} % rms '
                f'({100.0 * self.gravity_worst:.3g} % worst), mass matrix '
                f'{100.0 * self.mass_matrix:.3g} % rms '
                f'({100.0 * self.mass_matrix_worst:.3g} % worst) over {self.poses} poses')

    def __str__(self) -> str:
        """
        Give the one-line summary.

        :return: :meth:`summary`.
        """
        return self.summary()


def sample_poses(model: pin.Model, count: int = 200, seed: int = 0,
                 margin: float = 0.05) -> np.ndarray:
    """
    Draw joint positions uniformly within the model's position limits.

    Limits beyond +-pi (the planar arms have +-3 pi) are clipped to +-pi: a revolute joint
    repeats itself after a turn. Each range is then shrunk by ``margin`` of its width on
    each side, away from the joint stops.

    :param model: The Pinocchio model (its ``lowerPositionLimit``, ``upperPositionLimit``).
    :param count: Number of poses.
    :param seed: Seed of the draw.
    :param margin: Share of each range left out at either end [-], in [0, 0.5).
    :return: Joint positions, shape (count, nq) [rad].
    :raises ValueError: If the margin is out of range or a joint's range is empty.
    """
    if not 0.0 <= margin < 0.5:
        raise ValueError(f'margin must be in [0, 0.5), got {margin}')
    lower = np.clip(np.asarray(model.lowerPositionLimit, dtype=float), -math.pi, math.pi)
    upper = np.clip(np.asarray(model.upperPositionLimit, dtype=float), -math.pi, math.pi)
    if np.any(upper <= lower):
        raise ValueError(f'empty position range: lower {lower.tolist()} rad, '
                         f'upper {upper.tolist()} rad')
    width = upper - lower
    rng = np.random.default_rng(seed)
    return rng.uniform(lower + margin * width, upper - margin * width,
                       size=(count, model.nq))


def pose_errors(model: pin.Model, theta_true: np.ndarray, theta_est: np.ndarray,
                poses: Optional[np.ndarray] = None, count: int = 200,
                seed: int = 0) -> PoseErrors:
    """
    Compare the gravity torque and the mass matrix of two model parameter sets over poses.

    Both sets are put on copies of ``model`` (its kinematics and gravity, the given link
    inertias); ``model`` itself is not changed. Poses where the true arm is balanced
    (``|g_true|`` below 1e-9 of the largest over the poses) are left out of the gravity
    error; if every pose is, the gravity error is 0.

    :param model: The Pinocchio model of the arm.
    :param theta_true: True model parameters, 11 per joint (10 per link: [kg], [kg.m],
        [kg.m^2] about each joint frame; then the armatures [kg.m^2]), as
        :func:`natosc_ros.core.dynamics.model.link_parameters` gives them.
    :param theta_est: Estimated model parameters, the same way.
    :param poses: Joint positions, shape (k, nq) [rad]; default: :func:`sample_poses`.
    :param count: Number of poses to sample when none are given.
    :param seed: Seed of the sampled poses.
    :return: The errors.
    :raises NatoscError: If a set has the wrong size, a non-finite value or a mass <= 0.
    :raises ValueError: If the poses have the wrong shape or are empty.
    """
    if poses is None:
        poses = sample_poses(model, count=count, seed=seed)
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != model.nq or poses.shape[0] == 0:
        raise ValueError(f'poses: expected shape (k, {model.nq}) with k > 0, '
                         f'got {poses.shape}')
    true_model, est_model = model.copy(), model.copy()
    set_link_parameters(true_model, theta_true)
    set_link_parameters(est_model, theta_est)
    true_data, est_data = true_model.createData(), est_model.createData()
    gravity_true, gravity_diff, mass_true, mass_diff = [], [], [], []
    for q in poses:
        g_true = pin.computeGeneralizedGravity(true_model, true_data, q)
        g_est = pin.computeGeneralizedGravity(est_model, est_data, q)
        a_true = _mass_matrix(true_model, true_data, q)
        a_est = _mass_matrix(est_model, est_data, q)
        gravity_true.append(np.linalg.norm(g_true))
        gravity_diff.append(np.linalg.norm(g_est - g_true))
        mass_true.append(np.linalg.norm(a_true, 'fro'))
        mass_diff.append(np.linalg.norm(a_est - a_true, 'fro'))
    gravity_true, gravity_diff = np.array(gravity_true), np.array(gravity_diff)
    loaded = gravity_true > _BALANCED * gravity_true.max()
    gravity = gravity_diff[loaded] / gravity_true[loaded] if loaded.any() else np.zeros(1)
    mass = np.array(mass_diff) / np.array(mass_true)
    return PoseErrors(gravity=_rms(gravity), mass_matrix=_rms(mass),
                      gravity_worst=float(gravity.max()), mass_matrix_worst=float(mass.max()),
                      poses=len(poses))


def _mass_matrix(model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray:
    # crba fills the upper triangle only.
    upper = pin.crba(model, data, q)
    return np.triu(upper) + np.triu(upper, 1).T


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def planar_goal_errors(values: Dict[str, float], truth: Dict[str, float]) -> Tuple[float, float]:
    """
    Give the worst first-moment and second-moment errors as the goals define them.

    :param values: Identified base parameters by name.
    :param truth: True base parameters by name (``MZR``, ``MXR`` [kg.m], ``ZZR`` [kg.m^2]).
    :return: (worst MZR/MXR error, relative; MXR relative to max |MZR| where it is small,
        worst ZZR relative error).
    """
    largest = max(abs(v) for k, v in truth.items() if k.startswith('MZR'))
    first = max(abs(values[k] - v) / (max(abs(v), largest) if k.startswith('MXR') else abs(v))
                for k, v in truth.items() if k[:3] in ('MZR', 'MXR'))
    second = max(abs(values[k] / v - 1.0) for k, v in truth.items() if k.startswith('ZZR'))
    return first, second
