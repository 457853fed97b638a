r"""
The model-based strategy: every link's base parameters from a few natural oscillations.

Two layouts. ``all_free`` (the default): every joint free in each experiment, two
experiments per stage. In ``gravity`` mode with every link over-compensated (factors safely
above the truth, so the upright is a stable centre of all the arm's modes and the arm never
falls) the whole arm oscillates; in ``proportional`` mode it oscillates about the centre with
the gain. ``one_free``: one joint free at a time, from the tip to the base, the others held by
the controller's ``hold`` at the centre, two experiments per joint and stage. Around the upright
centre a free joint in ``gravity`` mode oscillates with ``omega^2 = K(f) / A_jj``, where the
restoring stiffness ``K`` is linear in the gravity factor ``f`` of its link: two
over-compensated experiments give the link's first moment (where ``omega^2`` would extrapolate
to zero) and the free joint's inertia (the slope); in ``proportional`` mode
``omega^2 = (kp A~_jj + K) / A_jj`` gives the inertia again, well conditioned.

Those linear relations are only the start and the plan. The solve compares each experiment
with the same experiment simulated with Pinocchio (the controller's law on a candidate of the
true arm, semi-implicit Euler as pybullet): ``all_free`` fits the records of every joint, piece
by piece, each piece from its own first measured state; ``one_free`` fits the free joint's
omega (analysed by the same :func:`~natosc_ros.core.oscillation.analyse`). The simulation
carries the swing's finite amplitude, the held joints' compliance and the discrete integrator.

The unknowns are base parameters (:mod:`~natosc_ros.core.base`): per joint the first moment
along the link (``MZR_j``), the moment of inertia about the joint axis (``ZZR_j``) and a viscous
friction (``FV_j``). This strategy needs a planar arm: a joint with no gravity stiffness at the
centre has nothing to oscillate.
"""

from dataclasses import dataclass, field, replace
import math
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import pinocchio as pin
from scipy.optimize import brentq, least_squares

from .arm import ArmDescription
from .base import base_parameters, BaseParameters
from .control import control_torque, ControlConfig
from .exceptions import NatoscError
from .model import ArmModel, Factors
from .oscillation import analyse, Oscillation, since_first

STAGES = ('gravity', 'inertia')
#: all_free: every joint free in each experiment, the whole records fitted; one_free: one
#: joint free at a time, tip to base, the others held, the omegas fitted.
LAYOUTS = ('all_free', 'one_free')


class StrategyError(NatoscError):
    """The strategy cannot plan or solve (a refused gain, a fall, no oscillation)."""


@dataclass(frozen=True)
class ModelSettings:
    """
    How the model strategy plans its experiments.

    :ivar gravity_omega: Target omega of the two gravity experiments [rad/s].
    :ivar inertia_omega: Target omega of the two inertia experiments [rad/s].
    :ivar periods: Periods to record, at the planned omega [-].
    :ivar prior_uncertainty: Largest relative error of the prior's first moments; the first
        gravity factor stays above it, so that the arm never falls [-].
    :ivar torque_share: Share of a joint's effort limit a planned experiment may use [-].
    :ivar hold_kp: Gain of the held joints [1/s^2].
    :ivar hold_kv: Damping of the held joints [1/s].
    :ivar min_seconds: Shortest record of an experiment [s].
    :ivar max_seconds: Longest record of an experiment; a planned record longer than this is
        refused, not cut [s].
    :ivar still_tolerance: Motion below this is standing still [rad].
    :ivar layout: One of :data:`LAYOUTS`.
    :ivar release_share: ``all_free``: share of the displacement the arm is released at; the
        light distal links swing several times as far as they start [-].
    :ivar segment: ``all_free``: length of the pieces a record is fitted in, each simulated
        from its own first measured state, so that the noise the controller fed back does
        not pile up along a record [s].
    """

    gravity_omega: Tuple[float, float] = (4.0, 5.7)
    inertia_omega: Tuple[float, float] = (4.0, 5.7)
    periods: float = 1.5
    prior_uncertainty: float = 0.25
    torque_share: float = 0.6
    hold_kp: float = 100.0
    hold_kv: float = 8.0
    min_seconds: float = 1.0
    max_seconds: float = 60.0
    still_tolerance: float = 1e-5
    layout: str = 'all_free'
    release_share: float = 1.0 / 3.0
    segment: float = 0.5

    def validated(self) -> 'ModelSettings':
        """
        Check the settings.

        :return: These settings.
        :raises NatoscError: Naming the setting and what is wrong.
        """
        for name in ('gravity_omega', 'inertia_omega'):
            a, b = getattr(self, name)
            if not (0.0 < a < b and math.isfinite(b)):
                raise NatoscError(f'{name} must be two increasing omegas > 0 rad/s, '
                                  f'got {[a, b]}')
        if not (0.0 <= self.prior_uncertainty < 1.0):
            raise NatoscError('prior_uncertainty must be in [0, 1), got '
                              f'{self.prior_uncertainty}')
        if not (0.0 < self.torque_share <= 1.0):
            raise NatoscError(f'torque_share must be in (0, 1], got {self.torque_share}')
        if not (self.periods > 0.5 and self.hold_kp > 0.0 and self.hold_kv >= 0.0):
            raise NatoscError('periods must be > 0.5, hold_kp > 0 and hold_kv >= 0')
        if not (0.0 < self.min_seconds <= self.max_seconds):
            raise NatoscError('min_seconds must be > 0 s and <= max_seconds')
        if self.layout not in LAYOUTS:
            raise NatoscError(f'layout must be one of {", ".join(LAYOUTS)}, got '
                              f'{self.layout!r}')
        if not (0.0 < self.release_share <= 1.0 and self.segment > 0.0):
            raise NatoscError('release_share must be in (0, 1] and segment > 0 s')
        return self


@dataclass(frozen=True, eq=False)
class Experiment:
    """
    One planned experiment: the controller's settings and where the arm starts.

    :ivar stage: ``gravity`` or ``inertia``.
    :ivar joint: Index of the free joint (``all_free``: the joint the log analyses).
    :ivar mode: The controller's mode: ``gravity`` or ``proportional``.
    :ivar gravity_factors: The controller's gravity factors [-].
    :ivar inertia_factors: The controller's inertia factors [-].
    :ivar kp: Gain of the free joint in ``proportional`` [1/s^2].
    :ivar start: Joint positions at the release [rad].
    :ivar center: Oscillation centre, the held joints' target [rad].
    :ivar updates: Updates to record.
    :ivar hold_kp: Gain of the held joints [1/s^2].
    :ivar hold_kv: Damping of the held joints [1/s].
    :ivar label: For the log.
    :ivar free: Which joints are free (a mask); None: ``joint`` only.
    """

    stage: str
    joint: int
    mode: str
    gravity_factors: np.ndarray
    inertia_factors: np.ndarray
    kp: float
    start: np.ndarray
    center: np.ndarray
    updates: int
    hold_kp: float
    hold_kv: float
    label: str
    free: Optional[np.ndarray] = None

    def free_mask(self) -> np.ndarray:
        """
        Give the free joints.

        :return: A mask, True for each free joint.
        """
        if self.free is not None:
            return np.array(self.free, dtype=bool)
        mask = np.zeros(len(self.start), dtype=bool)
        mask[self.joint] = True
        return mask

    def config(self, fall_limit: float = 10.0) -> ControlConfig:
        """
        Give the controller configuration of this experiment.

        :param fall_limit: The fall guard's excursion [rad].
        :return: The configuration (the free joints; the others held at ``center``).
        """
        return ControlConfig(mode=self.mode, kp=self.kp, kv=0.0, hold_kp=self.hold_kp,
                             hold_kv=self.hold_kv, q0=self.center, free=self.free_mask(),
                             fall_limit=fall_limit)


@dataclass(frozen=True, eq=False)
class Observation:
    """
    What one experiment measured.

    :ivar experiment: The experiment.
    :ivar t: Sample times [s].
    :ivar q: Joint positions, one row per sample [rad].
    :ivar dq: Joint velocities, one row per sample [rad/s].
    :ivar oscillation: The free joint's measured oscillation.
    """

    experiment: Experiment
    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    oscillation: Oscillation


@dataclass
class ModelIdentification:
    """
    Plan the model strategy's experiments, and solve the base parameters from them.

    Use: ``propose(stage)`` gives the next experiment or None when the stage is done;
    ``tell(experiment, t, q, dq, fell)`` hands back what it recorded; ``finish(stage)``
    runs the joint fit and gives the stage's summary. :attr:`theta` is the current estimate
    of the true link parameters, :meth:`base_values` its base parameters.

    :ivar arm: The arm description (its parameters are the prior).
    :ivar displacement: Release position of each joint when it is the free one [rad].
    :ivar center: Oscillation centre [rad].
    :ivar settings: The planning settings.
    """

    arm: ArmDescription
    displacement: np.ndarray
    center: np.ndarray
    settings: ModelSettings = field(default_factory=ModelSettings)

    def __post_init__(self):
        """Build the controller's replica, the candidate model and the base parameters."""
        if not self.arm.is_planar:
            raise StrategyError('the model strategy needs a planar arm (each joint must swing '
                                'against gravity at the centre); use strategy: paper')
        self.settings.validated()
        if self.arm.dof == 1 and self.settings.layout == 'all_free':
            # One joint: the layouts run the same experiments, and the omega fit of the full
            # displacement averages the noise better than pieces from noisy starts.
            self.settings = replace(self.settings, layout='one_free')
        self.dof = self.arm.dof
        self.controller = ArmModel(self.arm)
        self.prior = self.controller.prior.copy()
        self.theta = self.prior.copy()
        self.friction = np.zeros(self.dof)
        self.base: BaseParameters = base_parameters(self.controller.model, planar=True)
        self.plant = self.controller.model.copy()
        self.plant_data = self.plant.createData()
        self.limits = np.array(self.arm.effort_limits, dtype=float)
        self.observations: List[Observation] = []
        self.solved: Dict[str, set] = {stage: set() for stage in STAGES}
        self.unknowns: List[str] = []
        self.notes: List[str] = []

    # --- the estimate ---------------------------------------------------------------------

    def base_values(self, theta: Optional[np.ndarray] = None) -> Dict[str, float]:
        """
        Name the base parameters of an estimate.

        :param theta: Link parameters; default: the current estimate.
        :return: Base parameter name to value ([kg.m], [kg.m^2]).
        """
        return self.base.as_dict(self.base.of(self.theta if theta is None else theta))

    def _with(self, theta: np.ndarray, values: Dict[str, float]) -> np.ndarray:
        # A base parameter's own kept column enters it with weight 1 and no other one.
        theta = theta.copy()
        current = self.base.as_dict(self.base.of(theta))
        for name, value in values.items():
            if name.startswith('FV_'):
                continue
            theta[self.base.kept[self.base.names.index(name)]] += value - current[name]
        return theta

    def gravity_factors(self) -> np.ndarray:
        """
        Give the controller's gravity factors that realise the current first moments.

        :return: ``MZR_k (estimate) / MZR_k (prior)`` per joint [-].
        """
        estimate, prior = self.base_values(), self.base_values(self.prior)
        return np.array([estimate[f'MZR_{k + 1}'] / prior[f'MZR_{k + 1}']
                         for k in range(self.dof)])

    # --- planning -------------------------------------------------------------------------

    def propose(self, stage: str) -> Optional[Experiment]:
        """
        Plan the next experiment of a stage, from the tip to the base.

        :param stage: ``gravity`` or ``inertia``.
        :return: The experiment, or None when every joint has its two experiments.
        :raises StrategyError: If the planned experiment would exceed the effort limits, or
            the gain cannot beat the residual gravity error.
        """
        if self.settings.layout == 'all_free':
            return self._propose_all_free(stage)
        for joint in reversed(range(self.dof)):
            done = [o for o in self.observations
                    if o.experiment.stage == stage and o.experiment.joint == joint]
            standing = [o for o in done if not o.oscillation.fell]
            if len(standing) >= 2:
                continue
            if len(done) - len(standing) > 1:
                raise StrategyError(f'{self.arm.joint_names[joint]} fell twice in the '
                                    f'{stage} stage: the prior is further off than '
                                    'prior_uncertainty allows')
            index = len(standing)
            boost = 1.5 if len(done) > len(standing) else 1.0
            if stage == 'gravity':
                return self._plan_gravity(joint, index, boost)
            return self._plan_inertia(joint, index, boost)
        return None

    def _propose_all_free(self, stage: str) -> Optional[Experiment]:
        done = [o for o in self.observations if o.experiment.stage == stage]
        standing = [o for o in done if not o.oscillation.fell]
        if len(standing) >= 2:
            return None
        if len(done) - len(standing) > 1:
            raise StrategyError(f'the arm fell twice in the {stage} stage: the prior is further '
                                'off than prior_uncertainty allows')
        index = len(standing)
        boost = 1.5 if len(done) > len(standing) else 1.0
        label = f'{stage} all joints {index + 1}'
        n = self.dof
        start = self.center + self.settings.release_share * (self.displacement - self.center)
        base = self.gravity_factors()

        def make(x):
            gravity, kp, mode = (base * x, 0.0, 'gravity') if stage == 'gravity' else \
                (base, x, 'proportional')
            return Experiment(stage=stage, joint=n - 1, mode=mode, gravity_factors=gravity,
                              inertia_factors=np.ones(n), kp=float(kp), start=start,
                              center=self.center.copy(), updates=1,
                              hold_kp=self.settings.hold_kp, hold_kv=self.settings.hold_kv,
                              label=label, free=np.ones(n, dtype=bool))

        if stage == 'gravity':
            # Every link over-compensated by more than the prior can be off: the upright is
            # then a stable centre of all the arm's modes (the arm never falls).
            low = 1.0 + self.settings.prior_uncertainty
            wanted = low * (1.0, 1.3)[index] * boost
        else:
            # A fall here is gravity the law's gain did not beat: a stiffer law beats it.
            low = 1e-3
            wanted = self.settings.inertia_omega[index] ** 2 * boost ** 2
        cap = self._torque_cap(make, low, max(wanted, low))
        experiment = make(min(wanted, cap))
        if index == 1 and stage == 'gravity' and cap < low * 1.15:
            self._check_torque(make(low * 1.15))
        omegas = self._mode_omegas(experiment)
        if omegas is None:
            raise StrategyError(f'{label}: the planned closed loop is not a stable oscillation '
                                '(is the arm planar and upright at the centre?)')
        experiment = replace(experiment, updates=self._updates(
            experiment, self.settings.periods * 2.0 * math.pi / omegas.min()))
        self._check_torque(experiment)
        return experiment

    def _mode_omegas(self, experiment: Experiment) -> Optional[np.ndarray]:
        """Give the oscillation frequencies of the linearised loop [rad/s]; None: unstable."""
        n = self.dof
        stiffness, damping = self._linearised(self.theta, experiment)
        values = np.linalg.eigvals(np.block([[np.zeros((n, n)), np.eye(n)],
                                             [stiffness, damping]]))
        if np.any(values.real > 1e-2 * np.abs(values)) or \
                self.step_growth(experiment) > 1.0 + 1e-3:
            return None
        oscillating = np.abs(values[np.abs(values.imag) > 1e-9])
        return oscillating if len(oscillating) else None

    def _start(self, joint: int) -> np.ndarray:
        start = self.center.copy()
        start[joint] = self.displacement[joint]
        return start

    def linear_omega(self, theta: np.ndarray, experiment: Experiment,
                     friction: Optional[np.ndarray] = None) -> float:
        """
        Compute the free joint's small-oscillation omega of the closed loop, linearised.

        The controller's torque and the candidate's gravity are linearised at the centre;
        the mode is the one the free joint dominates. Used to plan and to start the fit.

        :param theta: Candidate link parameters (10 per joint).
        :param experiment: The experiment (mode, factors, gains).
        :param friction: Viscous friction per joint [N.m.s/rad]; default: the estimate.
        :return: omega [rad/s]; NaN if that mode is not an oscillation.
        """
        n, j = self.dof, experiment.joint
        stiffness, damping = self._linearised(theta, experiment, friction)
        system = np.block([[np.zeros((n, n)), np.eye(n)], [stiffness, damping]])
        values, vectors = np.linalg.eig(system)
        # An undamped mode may come out slightly unstable (a growth of 13 % in two periods
        # at most), which a record of a few periods does not notice.
        shares = np.abs(vectors[j]) / np.maximum(np.abs(vectors[:n]).sum(axis=0), 1e-300)
        mode = int(np.argmax(shares))
        if abs(values[mode].imag) <= 1e-9 or np.any(values.real > 1e-2 * np.abs(values)):
            return math.nan
        return float(abs(values[mode]))

    def _linearised(self, theta: np.ndarray, experiment: Experiment,
                    friction: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
        """Give ``(A^-1 K, A^-1 D)`` of the closed loop at the centre [1/s^2], [1/s]."""
        n = self.dof
        _set_theta(self.plant, theta)
        self.controller.update(None, Factors(experiment.gravity_factors,
                                             experiment.inertia_factors))
        config = experiment.config()
        center, zeros, eps = experiment.center, np.zeros(n), 1e-6
        free = np.full(n, np.inf)

        def torque(q, dq):
            net = control_torque(self.controller, config, q, dq, center, free)
            return net - pin.computeGeneralizedGravity(self.plant, self.plant_data, q)

        stiffness = np.column_stack([(torque(center + eps * e, zeros)
                                      - torque(center - eps * e, zeros)) / (2 * eps)
                                     for e in np.eye(n)])
        damping = np.column_stack([(torque(center, eps * e) - torque(center, -eps * e))
                                   / (2 * eps) for e in np.eye(n)])
        damping -= np.diag(self.friction if friction is None else friction)
        inverse = np.linalg.inv(pin.crba(self.plant, self.plant_data, center))
        return inverse @ stiffness, inverse @ damping

    def step_growth(self, experiment: Experiment) -> float:
        """
        Give the spectral radius of the sampled closed loop, one control step per update.

        The arm integrates semi-implicitly (``v+ = v + dt a``, ``q+ = q + dt v+``) with the
        torque of the step's start: a held joint whose effective damping ``lambda`` is past
        ``lambda dt < -2`` then rings at the sampling frequency, however stable the
        continuous loop is. A light held link beyond the free joint gets there: the free
        joint takes part of its inertia, so the same gains act on less.

        :param experiment: The experiment.
        :return: Largest ``|z|`` of the one-step map [-]; above 1 the record diverges.
        """
        n, dt = self.dof, self.arm.time_step
        stiffness, damping = self._linearised(self.theta, experiment)
        eye = np.eye(n)
        step = np.block([[eye + dt * dt * stiffness, dt * (eye + dt * damping)],
                         [dt * stiffness, eye + dt * damping]])
        return float(np.max(np.abs(np.linalg.eigvals(step))))

    def _solve_setting(self, make, low: float, high: float, omega: float) -> float:
        """Find the factor or gain in [low, high] whose planned omega is the target."""
        def gap(x):
            w = self.linear_omega(self.theta, make(x))
            return w - omega if math.isfinite(w) else math.nan

        # Scan upwards: too high a gain can make the loop unstable (NaN) before the end.
        grid = np.geomspace(low, high, 25)
        gaps = [gap(x) for x in grid]
        if gaps[0] >= 0.0:
            return low
        for k in range(1, len(grid)):
            if math.isnan(gaps[k]) and not math.isnan(gaps[k - 1]):
                return float(grid[k - 1])
            if gaps[k] >= 0.0:
                if math.isnan(gaps[k - 1]):
                    return float(grid[k])
                return float(brentq(gap, grid[k - 1], grid[k], xtol=1e-6 * grid[k]))
        return high

    def _plan_gravity(self, joint: int, index: int, boost: float) -> Experiment:
        base = self.gravity_factors()
        label = f'gravity {self.arm.joint_names[joint]} {index + 1}'

        def make(factor, updates=1):
            gravity = base.copy()
            gravity[joint] = factor
            return self._experiment('gravity', joint, 'gravity', gravity, 0.0, label,
                                    updates)

        # Safely over-compensated: above the truth even if the prior is off by the margin.
        floor = base[joint] * (1.0 + self.settings.prior_uncertainty)
        cap = self._torque_cap(make, floor, base[joint] * 6.0)
        targets = [self._solve_setting(make, floor, cap, omega)
                   for omega in self.settings.gravity_omega]
        if index == 0:
            # A heavy proximal link reaches the effort share below the second target: the
            # first one goes halfway, so that the two stay apart.
            factor = min(targets[0], 0.5 * (floor + cap)) if targets[1] >= cap else targets[0]
        else:
            first = self._of('gravity', joint)[0].experiment.gravity_factors[joint]
            factor = max(targets[1], first * 1.2)
            if factor > cap:
                if cap < first * 1.1:
                    self._check_torque(make(first * 1.1))
                factor = cap
        return self._finalise(make(min(factor * boost, cap)))

    def _torque_cap(self, make, low: float, high: float) -> float:
        """Give the highest setting in [low, high] whose release stays within the share."""
        if self._torque_ratio(make(high)) <= 0.99:
            return high
        if self._torque_ratio(make(low)) > 0.99:
            self._check_torque(make(low))
            return low
        return float(brentq(lambda x: self._torque_ratio(make(x)) - 0.99, low, high,
                            xtol=1e-6 * high))

    def _plan_inertia(self, joint: int, index: int, boost: float = 1.0) -> Experiment:
        gravity = self.gravity_factors()
        label = f'inertia {self.arm.joint_names[joint]} {index + 1}'

        def make(kp, updates=1):
            return self._experiment('inertia', joint, 'proportional', gravity, kp, label,
                                    updates)

        # How much gravity stiffness is left: small once this joint's gravity is solved.
        full = self.linear_omega(self.theta, replace(
            make(0.0), mode='gravity', gravity_factors=np.full(self.dof, 2.0)))
        share = 0.01 if f'MZR_{joint + 1}' in self.solved['gravity'] else \
            self.settings.prior_uncertainty
        self.controller.update(None, Factors(gravity, np.ones(self.dof)))
        estimated = float(self.controller.mass_matrix(self.center)[joint, joint])
        # The most kp can be while the release torque stays within the share of the limit.
        highest = self._torque_cap(make, 1e-3, self.settings.torque_share * self.limits[joint]
                                   / (estimated * max(abs(self.displacement[joint]), 1e-3)))
        targets = [self._solve_setting(make, 1e-3, highest, omega)
                   for omega in self.settings.inertia_omega]
        # As for gravity: below the effort share, two gains that stay apart.
        first_kp = min(targets[0], 0.5 * highest) if targets[1] >= highest else targets[0]
        kp = first_kp
        if index == 1:
            kp = self._of('inertia', joint)[0].experiment.kp
            if highest < kp * 1.2:
                self._check_torque(make(kp * 1.2))
            kp = max(targets[1], kp * 1.2)
        if boost > 1.0:
            # A retry after a fall: a stiffer law beats the gravity the first one did not.
            kp = min(kp * boost ** 2, max(highest, kp))
        # omega^2 of the full gravity stiffness over the inertia, scaled by the share left.
        if math.isfinite(full) and first_kp <= 3.0 * share * full * full:
            raise StrategyError(
                f'kp {first_kp:.3g} 1/s^2 on {self.arm.joint_names[joint]} does not clearly '
                f'beat a residual gravity stiffness of up to {share * full * full:.3g} '
                '1/s^2 (omega^2): identify gravity first, or raise inertia_omega')
        return self._finalise(make(kp))

    def _finalise(self, experiment: Experiment) -> Experiment:
        # Less damping on the held joints until the sampled loop is stable (see step_growth);
        # the free joint's own mode is undamped, |z| = 1.
        while self.step_growth(experiment) > 1.0 + 1e-3 and experiment.hold_kv > 0.5:
            experiment = replace(experiment, hold_kv=experiment.hold_kv * 0.7)
        omega = self.linear_omega(self.theta, experiment)
        if not math.isfinite(omega):
            raise StrategyError(f'{experiment.label}: the planned closed loop does not '
                                'oscillate (is the arm planar and upright at the centre?)')
        experiment = replace(experiment, updates=self._updates(
            experiment, self.settings.periods * 2.0 * math.pi / omega))
        self._check_torque(experiment)
        return experiment

    def _experiment(self, stage, joint, mode, gravity, kp, label, updates) -> Experiment:
        s = self.settings
        return Experiment(stage=stage, joint=joint, mode=mode, gravity_factors=gravity,
                          inertia_factors=np.ones(self.dof), kp=float(kp),
                          start=self._start(joint), center=self.center.copy(),
                          updates=updates, hold_kp=s.hold_kp, hold_kv=s.hold_kv, label=label)

    def _updates(self, experiment: Experiment, seconds: float) -> int:
        """Give the updates of a record of ``seconds`` [s]; refuse one over max_seconds."""
        s = self.settings
        if seconds > s.max_seconds:
            raise StrategyError(f'{experiment.label}: the planned record of {seconds:.1f} s is '
                                f'longer than max_seconds {s.max_seconds} s: raise the omegas')
        return int(round(max(seconds, s.min_seconds) / self.arm.time_step))

    def _release_torque(self, experiment: Experiment) -> np.ndarray:
        self.controller.update(None, Factors(experiment.gravity_factors,
                                             experiment.inertia_factors))
        zeros = np.zeros(self.dof)
        return control_torque(self.controller, experiment.config(), experiment.start, zeros,
                              experiment.center, np.full(self.dof, np.inf))

    def _torque_ratio(self, experiment: Experiment) -> float:
        """Give the release torque's largest share of the allowed effort [-]."""
        limit = self.settings.torque_share * self.limits
        return float(np.max(np.abs(self._release_torque(experiment)) / limit))

    def _check_torque(self, experiment: Experiment) -> None:
        tau = self._release_torque(experiment)
        limit = self.settings.torque_share * self.limits
        if np.any(np.abs(tau) > limit):
            worst = int(np.argmax(np.abs(tau) / limit))
            raise StrategyError(
                f'{experiment.label}: the release needs {abs(tau[worst]):.2f} N.m on '
                f'{self.arm.joint_names[worst]}, above {limit[worst]:.2f} N.m '
                f'({self.settings.torque_share:.0%} of its limit): lower gravity_omega / '
                'inertia_omega or the displacement')

    # --- measuring and solving ------------------------------------------------------------

    def tell(self, experiment: Experiment, t: np.ndarray, q: np.ndarray, dq: np.ndarray,
             fell: bool = False) -> Observation:
        """
        Hand back what an experiment recorded; solve its joint when its pair is complete.

        :param experiment: The experiment that ran.
        :param t: Sample times [s].
        :param q: Joint positions, one row per sample [rad].
        :param dq: Joint velocities, one row per sample [rad/s].
        :param fell: The fall guard stopped it.
        :return: The observation, with the free joint's measured oscillation.
        """
        t, q, dq = since_first(t), np.asarray(q, dtype=float), np.asarray(dq, dtype=float)
        j = experiment.joint
        oscillation = analyse(t, q[:, j], experiment.center[j], 10.0,
                              self.settings.still_tolerance, fell=fell)
        observation = Observation(experiment, t, q, dq, oscillation)
        self.observations.append(observation)
        if experiment.free is not None:
            # All joints free: the whole record is the measurement, not one joint's omega.
            if not fell and np.ptp(q[:, j]) < self.settings.still_tolerance:
                raise StrategyError(f'{experiment.label}: the arm did not move')
            standing = [o for o in self.observations
                        if o.experiment.stage == experiment.stage and not o.oscillation.fell]
            if not fell and len(standing) == 2:
                self._solve_all(experiment.stage)
            return observation
        if not fell and not oscillation.enough:
            raise StrategyError(f'{experiment.label}: {oscillation.reason}')
        pair = self._of(experiment.stage, j)
        if len(pair) == 2:
            self._solve_joint(experiment.stage, j, pair)
        return observation

    def _of(self, stage: str, joint: int) -> List[Observation]:
        return [o for o in self.observations if o.experiment.stage == stage
                and o.experiment.joint == joint and not o.oscillation.fell]

    def _solve_joint(self, stage: str, joint: int, pair: Sequence[Observation]) -> None:
        names = [f'MZR_{joint + 1}', f'ZZR_{joint + 1}']
        for name in names:
            if name not in self.unknowns:
                self.unknowns.append(name)
        observations = [o for o in self.observations
                        if o.experiment.joint == joint and not o.oscillation.fell]
        if stage == 'inertia' and names[0] in self.solved['gravity']:
            names = names[1:]
        damping = np.mean([o.oscillation.damping for o in observations])
        if math.isfinite(damping) and damping > 2e-3:
            # A damped swing: the joint's viscous friction is one more unknown, fitted to the
            # measured damping ratio (zeta = b / (2 A omega) for a lone joint).
            omega = np.mean([o.oscillation.omega for o in observations])
            _set_theta(self.plant, self.theta)
            inertia = pin.crba(self.plant, self.plant_data, self.center)[joint, joint]
            self.friction[joint] = max(self.friction[joint], 2.0 * damping * omega * inertia)
            names.append(f'FV_{joint + 1}')
            if names[-1] not in self.unknowns:
                self.unknowns.append(names[-1])
        # The linearised loop gives the start; the simulated experiments give the answer.
        self.theta = self._fit(names, observations, linear=True)
        self.theta = self._fit(names, observations)
        self.solved[stage].update(names)

    def _solve_all(self, stage: str) -> None:
        names = [f'{kind}_{k + 1}' for k in range(self.dof) for kind in ('MZR', 'ZZR')]
        friction = [f'FV_{k + 1}' for k in range(self.dof)]
        for name in names + friction:
            if name not in self.unknowns:
                self.unknowns.append(name)
        observations = [o for o in self.observations
                        if o.experiment.free is not None and not o.oscillation.fell]
        self.theta = self._fit_records(names + friction, observations)
        self.solved[stage].update(names)

    def _fit_records(self, names: Sequence[str],
                     observations: Sequence[Observation]) -> np.ndarray:
        """Fit the named unknowns to whole records, piece by piece; set friction, give theta."""
        start = self._values()
        scale = np.array([max(abs(start[n]), 1e-2 if n.startswith('FV_') else 1e-6)
                          for n in names])
        length = max(int(round(self.settings.segment / self.arm.time_step)), 2)

        def residual(x):
            values = dict(zip(names, x * scale))
            theta = self._with(self.theta, values)
            friction = self._friction_with(values, lowest=-math.inf)
            errors = []
            for o in observations:
                for a in range(0, len(o.t) - 1, length):
                    b = min(a + length + 1, len(o.t))
                    _, q = simulate(self.plant, self.plant_data, theta, self.controller,
                                    o.experiment, o.q[a], o.dq[a], o.t[a:b], self.limits,
                                    friction)
                    steps = np.clip(np.round((o.t[a:b] - o.t[a]) / (o.t[1] - o.t[0])),
                                    0, len(q) - 1).astype(int)
                    errors.append((q[steps[1:]] - o.q[a + 1:b]).ravel())
            return np.concatenate(errors)

        x0 = np.array([start[n] for n in names]) / scale
        fit = least_squares(residual, x0, method='lm', diff_step=1e-6, x_scale='jac')
        rms = float(np.sqrt(np.mean(fit.fun ** 2)))
        if rms > 1e-2:
            raise StrategyError(f'the records are not reproduced: {rms:.3g} rad rms after the '
                                'fit (a fall caught late, or a prior further off than '
                                'prior_uncertainty)')
        values = dict(zip(names, fit.x * scale))
        self.friction = self._friction_with(values, lowest=-math.inf)
        return self._with(self.theta, values)

    def finish(self, stage: str) -> str:
        """
        Fit every unknown so far to every experiment so far, and summarise the stage.

        :param stage: The stage that ended.
        :return: One line: the stage's base parameters.
        """
        standing = [o for o in self.observations if not o.oscillation.fell]
        # all_free: tell() fitted every record so far when the stage's pair was complete.
        if self.settings.layout == 'one_free' and len(self.unknowns) > 2:
            self.theta = self._fit(self.unknowns, standing)
        count = sum(1 for o in self.observations if o.experiment.stage == stage)
        # The values go in one line for the whole run (summary()): a later stage refits
        # them, so a stage's own values would be stale by the end.
        fitted = [n for n in self.base.names if n in self.solved[stage]]
        return f'{stage}: {count} experiments, fitted ' + ', '.join(fitted)

    def summary(self) -> str:
        """
        Give the identified base parameters in one line.

        :return: ``identified MZR_1 ..., ...; from the prior MXR_1, ...`` ([kg.m], [kg.m^2]).
        """
        values = self.base_values()
        solved = set().union(*self.solved.values())
        line = 'identified ' + ', '.join(f'{n} {values[n]:.6g}' for n in self.base.names
                                         if n in solved)
        prior = [n for n in self.base.names if n not in solved]
        return line + ('; from the prior ' + ', '.join(prior) if prior else '')

    def fitted(self, observation: Observation) -> Tuple[np.ndarray, np.ndarray]:
        """
        Replay a record on the current estimate, the way the fit compared it.

        :param observation: An observation of this strategy.
        :return: (times [s], positions [rad]); with every joint free, one piece per
            ``segment`` seconds, each from its measured start, NaN rows between them.
        """
        o = observation
        if o.experiment.free is None:
            return simulate(self.plant, self.plant_data, self.theta, self.controller,
                            o.experiment, o.q[0], o.dq[0], o.t, self.limits, self.friction)
        length = max(int(round(self.settings.segment / self.arm.time_step)), 2)
        times, positions = [], []
        gap = np.full((1, self.dof), np.nan)
        for a in range(0, len(o.t) - 1, length):
            b = min(a + length + 1, len(o.t))
            t, q = simulate(self.plant, self.plant_data, self.theta, self.controller,
                            o.experiment, o.q[a], o.dq[a], o.t[a:b], self.limits,
                            self.friction)
            times += [t, [np.nan]]
            positions += [q, gap]
        return np.concatenate(times), np.concatenate(positions)

    def _values(self) -> Dict[str, float]:
        values = self.base_values()
        values.update({f'FV_{k + 1}': float(b) for k, b in enumerate(self.friction)})
        return values

    def _friction_with(self, values: Dict[str, float], lowest: float = 0.0) -> np.ndarray:
        # The omega fit keeps friction physical; the record fit leaves it signed, smooth at 0.
        friction = self.friction.copy()
        for name, value in values.items():
            if name.startswith('FV_'):
                friction[int(name[3:]) - 1] = max(value, lowest)
        return friction

    def _fit(self, names: Sequence[str], observations: Sequence[Observation],
             linear: bool = False) -> np.ndarray:
        """Fit the named unknowns to the observations; set the friction, give theta."""
        start = self._values()
        scale = np.array([max(abs(start[n]), 1e-3 if n.startswith('FV_') else 1e-6)
                          for n in names])
        damped = any(n.startswith('FV_') for n in names)
        if linear:
            # The swing's amplitude and the integrator shift omega by a nearly constant
            # ratio, measured once on the current estimate.
            ratios = []
            for o in observations:
                simulated = self._predicted(self.theta, self.friction, o)[0]
                lin = self.linear_omega(self.theta, o.experiment)
                ratios.append(simulated / lin if simulated < 1e3 and math.isfinite(lin)
                              else 1.0)

        def residual(x):
            values = dict(zip(names, x * scale))
            theta, friction = self._with(self.theta, values), self._friction_with(values)
            errors = []
            for k, o in enumerate(observations):
                if linear:
                    w = ratios[k] * self.linear_omega(theta, o.experiment, friction)
                    omega, zeta = (w if math.isfinite(w) else 0.0), o.oscillation.damping
                else:
                    omega, zeta = self._predicted(theta, friction, o)
                errors.append(omega / o.oscillation.omega - 1.0)
                if damped and not linear and math.isfinite(o.oscillation.damping):
                    errors.append(0.1 * (zeta - o.oscillation.damping))
            return np.array(errors)

        x0 = np.array([start[n] for n in names]) / scale
        if not np.all(np.isfinite(residual(x0))):
            raise StrategyError(
                'the fit of ' + ', '.join(names) + ' has no finite start: measured omegas '
                + ', '.join(f'{o.oscillation.omega:.4g}' for o in observations) + ' rad/s')
        fit = least_squares(residual, x0, method='lm' if len(residual(x0)) >= len(names)
                            else 'trf', diff_step=1e-6)
        # A candidate that reproduces the measured omegas does so to 1e-4 or better; one
        # that misses by a percent is a wrong minimum, not an estimate.
        if not linear and np.max(np.abs(fit.fun)) > 1e-2:
            raise StrategyError(
                'the fit of ' + ', '.join(names) + ' does not reproduce the measured omegas '
                f'(worst {np.max(np.abs(fit.fun)):.1%} off): see experiments.jsonl')
        values = dict(zip(names, fit.x * scale))
        self.friction = self._friction_with(values)
        return self._with(self.theta, values)

    def _predicted(self, theta: np.ndarray, friction: np.ndarray,
                   observation: Observation) -> Tuple[float, float]:
        t, q = simulate(self.plant, self.plant_data, theta, self.controller,
                        observation.experiment, observation.q[0], observation.dq[0],
                        observation.t, self.limits, friction)
        j = observation.experiment.joint
        # At the recorded samples only: a sample the recorder missed is missing from both.
        dt = t[1] - t[0] if len(t) > 1 else 1.0
        index = np.clip(np.round((observation.t - t[0]) / dt).astype(int), 0, len(t) - 1)
        predicted = analyse(t[index], q[index, j], observation.experiment.center[j], 10.0,
                            self.settings.still_tolerance)
        # A candidate that falls or stands still is far off: a large, finite residual.
        if not (predicted.enough and predicted.omega > 0):
            return 1e3, 0.0
        return predicted.omega, predicted.damping if math.isfinite(predicted.damping) else 0.0


def _set_theta(model: pin.Model, theta: np.ndarray) -> None:
    for j in range(1, model.njoints):
        model.inertias[j] = pin.Inertia.FromDynamicParameters(theta[10 * (j - 1):10 * j])


def simulate(plant: pin.Model, data: pin.Data, theta: np.ndarray, controller: ArmModel,
             experiment: Experiment, q0: np.ndarray, dq0: np.ndarray, times: np.ndarray,
             limits: np.ndarray, friction: Optional[np.ndarray] = None
             ) -> Tuple[np.ndarray, np.ndarray]:
    """
    Simulate an experiment on a candidate arm: the controller's law, semi-implicit Euler.

    :param plant: Pinocchio model of the candidate (its inertias are overwritten).
    :param data: Its data.
    :param theta: The candidate's link parameters (10 per joint).
    :param controller: The controller's model (its factors are set to the experiment's).
    :param experiment: The experiment.
    :param q0: Positions of the first recorded sample [rad].
    :param dq0: Velocities of the first recorded sample [rad/s].
    :param times: The recorded sample times [s]; the simulation samples them.
    :param limits: Effort limits [N.m].
    :param friction: Viscous friction per joint [N.m.s/rad]; default: none.
    :return: (times [s], positions [rad], one row per sample).
    """
    _set_theta(plant, theta)
    controller.update(None, Factors(experiment.gravity_factors, experiment.inertia_factors))
    config = experiment.config()
    dt = float(np.median(np.diff(times)))
    steps = int(round((times[-1] - times[0]) / dt))
    q, dq = np.array(q0, dtype=float), np.array(dq0, dtype=float)
    viscous = np.zeros(len(q)) if friction is None else np.asarray(friction, dtype=float)
    out = np.empty((steps + 1, len(q)))
    out[0] = q
    for k in range(steps):
        tau = control_torque(controller, config, q, dq, experiment.center, limits)
        dq = dq + dt * pin.aba(plant, data, q, dq, tau - viscous * dq)
        q = q + dt * dq
        out[k + 1] = q
    return times[0] + dt * np.arange(steps + 1), out
