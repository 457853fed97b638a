r"""
Planning the poses, releases and gains of the pose experiments, before any of them runs.

Candidates are drawn inside the joint limits (less a margin); each is checked on the prior
for what would stop it on the arm: the release torque within a share of the effort limits,
a gain that beats the gravity stiffness the prior may have wrong, and a predicted swing that
stays inside the joint limits and the fall limit without saturating. Each admissible
candidate is then replayed on the prior with sensitivities (:mod:`.replay`), which gives the
information ``J^T J`` its record will carry about the base parameters; the plan takes, one
at a time, the candidate that raises ``log det`` of the total information most (D-optimal
design) and reports the rank and condition number of what it chose. A plan that leaves a
base parameter acting in gravity undetermined is refused before anything moves.
"""

from dataclasses import dataclass, field, replace
import math
from typing import List, Optional, Sequence, Tuple

import numpy as np
import pinocchio as pin

from .experiments import PoseExperiment, Record
from .fit import information_each
from .replay import ClosedLoop, Shot
from .workers import default_workers, LoopWorkers
from ..dynamics.control import control_torque
from ..exceptions import NatoscError


class PlanningError(NatoscError):
    """No admissible plan: the reason names the joint and the limit."""


@dataclass(frozen=True)
class PlanSettings:
    """
    How the pose experiments are planned.

    :ivar experiments: Experiments in the plan.
    :ivar duration: Length of each record [s].
    :ivar omega: Target natural frequency of the law, ``kp = omega^2`` [rad/s].
    :ivar amplitude: Release displacement of each joint from its pose [rad].
    :ivar margin: Share of each joint's range kept free at both ends [-].
    :ivar torque_share: Share of each effort limit the release may need [-].
    :ivar prior_uncertainty: Relative error the prior's gravity may have; the gain must
        beat that much gravity stiffness twice over [-].
    :ivar candidates: Candidate experiments drawn.
    :ivar expected_noise: Position noise assumed when predicting what the plan determines
        [rad].
    :ivar seed: Seed of the candidates.
    :ivar fall_limit: Excursion from the pose that is a fall [rad].
    :ivar offset_share: Share of the fall limit the centre may move for a gravity off by
        ``prior_uncertainty``; the gain is raised until it does not [-].
    :ivar segment: Length of a replayed piece, as the fit uses [s].
    :ivar robustness: Arms within the prior's uncertainty each candidate is replayed on; a
        candidate on which one of them falls is not admissible.
    :ivar coulomb: Coulomb friction the arm may have on any joint [N.m]; releases and
        gains are sized so that it does not stop a swing (:func:`outlast_friction`).
    :ivar friction_amplitude: Largest release displacement that sizing may give [rad].
    :ivar friction_ratio: Least pull of any joint at a release, in Coulomb frictions: the
        more, the longer a swing lasts, and the more torque it takes [-].
    :ivar compensate: The experiments' law compensates ``coulomb`` on every joint
        (``c~ tanh(dq / coulomb_velocity)``, from the measured velocities): a swing then
        loses its energy to the viscous friction and to what the compensation misses.
    :ivar compensated_ratio: ``friction_ratio`` of a compensated law: the pull must still
        break the stiction where a swing turns, against a compensation that lags the
        measured velocity [-].
    :ivar coulomb_velocity: Width of the compensation [rad/s]: wider than the noise of the
        measured velocities, narrower than a swing's speed.
    :ivar delay: Steps the arm's interface is expected to act late by (a command answers
        a state that many steps old), which the predicted swings carry: a late law pumps
        energy into a swing, at about ``kp (delay + 1/2) dt / 2`` per second. 0 by default:
        at 1 kHz the friction the prediction leaves out takes more than a step's delay
        pumps in, and with 1 the planner refuses poses the arm swings well at [steps].
    :ivar lag_damping: The experiments' law damps with ``kv = kp (delay + 1/2) dt``, from
        the measured velocities: that cancels, to first order, the energy a command acting
        ``delay`` steps late, and held over its step, pumps into a swing; the fit replays
        the law as it ran. Off by default: a slow interface gets it from the strategy
        (:func:`.strategy.slow_interface`, with ``delay`` 1); at 1 kHz and 500 Hz the energy
        a step late pumps in offsets friction and lengthens the swings, and damping it away
        made the real-arm estimates worse (the 3-DOF off-axis arm's first moments 3.4e-4 ->
        3.1e-3). An arm with stated velocity limits tries it first
        (:meth:`.strategy.PoseStrategy.planned`).
    :ivar stiffest: Largest ``omega dt = sqrt(kp) dt`` a law may have [-]: a stiffer one
        turns too far within a step for the lag's first-order picture (and its damping) to
        hold. None by default; a slow interface's plan tries 0.15 first (``kp`` 225 1/s^2
        at 100 Hz), which keeps the Panda on its feet there.
    :ivar velocity_limits: Each joint's velocity limit [rad/s], infinite where none is stated
        (:func:`.moves.stated_velocity_limits`), or None: swings are not bounded. A robot that
        exceeds one stops with a reflex, so the experiments stay inside them by construction:
        a release is narrowed on a joint whose swing would exceed them, and a candidate whose
        predicted swing does is refused.
    :ivar velocity_share: Share of each velocity limit a swing predicted on the prior may
        reach; on the arms within the prior's uncertainty, :data:`GUARDED_SHARE` [-].
    :ivar slow_down: A candidate whose predicted swing passes its velocity limits is slowed
        (a stiffer law, a narrower release; up to three times) rather than refused at once.
        Off by default: :meth:`.strategy.PoseStrategy.planned` tries it where the first
        attempt finds too few candidates, as on the iiwa.
    :ivar workers: Processes the candidates are judged in; 0: as many as pay for the arm
        (:func:`.workers.default_workers`); 1: none (in this process). The plan is the same
        whatever the count.
    """

    experiments: int = 8
    duration: float = 3.0
    omega: float = 2.0 * math.pi
    amplitude: float = 0.05
    margin: float = 0.25
    torque_share: float = 0.6
    prior_uncertainty: float = 0.3
    candidates: int = 24
    expected_noise: float = 1e-4
    seed: int = 0
    fall_limit: float = 1.0
    offset_share: float = 0.2
    segment: float = 0.25
    robustness: int = 3
    coulomb: float = 0.0
    friction_amplitude: float = 0.25
    friction_ratio: float = 25.0
    compensate: bool = False
    compensated_ratio: float = 3.0
    coulomb_velocity: float = 0.05
    delay: int = 0
    lag_damping: bool = False
    stiffest: float = math.inf
    velocity_limits: Optional[Tuple[float, ...]] = None
    velocity_share: float = 0.8
    slow_down: bool = False
    workers: int = 0

    def validated(self) -> 'PlanSettings':
        """
        Check the settings.

        :return: These settings.
        :raises NatoscError: Naming the setting and what is wrong.
        """
        checks = (('experiments', self.experiments >= 1),
                  ('duration', 0.1 <= self.duration <= 600.0),
                  ('omega', 0.0 < self.omega < 1e3),
                  ('amplitude', 0.0 < self.amplitude < 1.0),
                  ('margin', 0.0 <= self.margin < 0.5),
                  ('torque_share', 0.0 < self.torque_share <= 1.0),
                  ('prior_uncertainty', 0.0 <= self.prior_uncertainty < 1.0),
                  ('candidates', self.candidates >= self.experiments),
                  ('workers', self.workers >= 0),
                  ('expected_noise', self.expected_noise > 0.0),
                  ('fall_limit', self.fall_limit > self.amplitude),
                  ('offset_share', 0.0 < self.offset_share < 1.0),
                  ('segment', self.segment > 0.0),
                  ('robustness', self.robustness >= 0),
                  ('coulomb', 0.0 <= self.coulomb < 1e3),
                  ('friction_amplitude', 0.0 < self.friction_amplitude < self.fall_limit),
                  ('friction_ratio', self.friction_ratio >= 1.0),
                  ('compensated_ratio', self.compensated_ratio >= 1.0),
                  ('coulomb_velocity', 0.0 < self.coulomb_velocity < 1e3),
                  ('delay', 0 <= self.delay <= 100),
                  ('stiffest', self.stiffest > 0.0),
                  ('velocity_share', 0.0 < self.velocity_share <= 1.0),
                  ('velocity_limits', self.velocity_limits is None
                   or all(v > 0.0 for v in self.velocity_limits)))
        for name, ok in checks:
            if not ok:
                raise NatoscError(f'plan setting {name} is out of range: '
                                  f'{getattr(self, name)!r}')
        return self


@dataclass(frozen=True, eq=False)
class Plan:
    """
    The chosen experiments and what they are predicted to determine.

    :ivar experiments: In the order to run them.
    :ivar reserve: Admissible candidates not chosen, best first (replacements for a fall).
    :ivar rank: Rank of the plan's information about the unknowns.
    :ivar condition: Condition number of the plan's information, prior-scaled [-].
    :ivar predicted_std: Predicted standard deviation of each unknown at
        ``expected_noise``.
    :ivar rejected: Why candidates were not admissible: (the first reason of a kind, how
        many candidates had one of that kind).
    :ivar settings: The settings it was planned with (a fallback's, where the first were
        refused); a re-plan keeps them.
    :ivar done: Leading experiments that had run when it was planned (a re-plan's, which
        rank, condition and predicted_std count in).
    :ivar validation: Experiments at poses of their own whose records are not fitted: the
        identified model's prediction of them is the run's check (admissible candidates not
        chosen).
    """

    experiments: Tuple[PoseExperiment, ...]
    reserve: Tuple[PoseExperiment, ...]
    rank: int
    condition: float
    predicted_std: np.ndarray
    rejected: Tuple[Tuple[str, int], ...] = field(default=())
    settings: Optional[PlanSettings] = None
    done: int = 0
    validation: Tuple[PoseExperiment, ...] = ()


def plan_choices(settings: PlanSettings) -> str:
    """
    Say how a plan's laws and releases were chosen, where a fallback chose them.

    :param settings: The settings the plan was made with (:attr:`Plan.settings`).
    :return: A clause for the plan's log line, such as ``laws damped for the lag, swings
        slowed for the velocity limits``; empty for the defaults.
    """
    choices = []
    if settings.lag_damping:
        choices.append('laws damped for the lag')
    if settings.compensate and settings.coulomb > 0.0:
        choices.append('Coulomb friction compensated')
    elif settings.coulomb > 0.0 and settings.friction_ratio != PlanSettings.friction_ratio:
        choices.append(f'pulls of {settings.friction_ratio:g} times the Coulomb friction')
    if settings.slow_down:
        choices.append('swings slowed for the velocity limits (stiffer laws, narrower '
                       'releases)')
    if math.isfinite(settings.stiffest):
        choices.append(f'omega dt at most {settings.stiffest:g}')
    return ', '.join(choices)


def usable_range(model: pin.Model, margin: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Give the joint range poses are drawn from: the limits less a margin, within +-pi.

    :param model: The Pinocchio model (its position limits).
    :param margin: Share of each range kept free at both ends [-].
    :return: (lower, upper) [rad].
    """
    lower = np.maximum(np.where(np.isfinite(model.lowerPositionLimit),
                                model.lowerPositionLimit, -math.pi), -math.pi)
    upper = np.minimum(np.where(np.isfinite(model.upperPositionLimit),
                                model.upperPositionLimit, math.pi), math.pi)
    span = upper - lower
    return lower + margin * span, upper - margin * span


def gravity_stiffness(loop: ClosedLoop, q: np.ndarray) -> np.ndarray:
    """
    Give the controller model's gravity stiffness ``dg~/dq``.

    :param loop: The closed loop (its controller model).
    :param q: Joint positions [rad].
    :return: ``dg~/dq`` [N.m/rad].
    """
    model, data = loop.controller.model, loop.controller.data
    return pin.computeGeneralizedGravityDerivatives(model, data, q).copy()


def stiffness_spread(loop: ClosedLoop, q: np.ndarray, uncertainty: float) -> float:
    """
    Give how far the truth's gravity stiffness may be from the model's, per unit inertia.

    The truth's ``dg/dq`` may differ from the model's by ``uncertainty`` of it; the law's
    stiffness ``kp A~`` must beat twice that, or the pose is not a stable centre.

    :param loop: The closed loop (its controller model).
    :param q: The pose [rad].
    :param uncertainty: Relative error of the prior's gravity [-].
    :return: ``uncertainty max|eig(A~^-1 dg~/dq)|`` [1/s^2].
    """
    mass = loop.controller.mass_matrix(q)
    stiffness = gravity_stiffness(loop, q)
    rates = np.linalg.eigvals(np.linalg.solve(mass, stiffness))
    return float(uncertainty * np.abs(rates).max())


def offset_gain(loop: ClosedLoop, q: np.ndarray, error: np.ndarray, offset: float) -> float:
    """
    Give the gain that keeps the centre within ``offset`` of the pose for a wrong gravity.

    The centre sits where ``kp A~ (q_c - q0) = g~ - g``; a gravity off by up to ``error``
    per joint moves it by up to ``|A~^-1| error / kp``.

    :param loop: The closed loop (its controller model).
    :param q: The pose [rad].
    :param error: Largest gravity error per joint [N.m].
    :param offset: Largest centre offset to allow [rad].
    :return: The smallest such gain [1/s^2].
    """
    shift = np.abs(np.linalg.inv(loop.controller.mass_matrix(q))) @ np.asarray(error)
    return float(shift.max() / offset)


#: Rounds of :func:`outlast_friction` raising the gain against the velocity caps.
RAISES = 8


def outlast_friction(loop: ClosedLoop, q0: np.ndarray, gain: float,
                     displacement: np.ndarray, coulomb: float, largest: float,
                     pulled_at: Optional[float] = None,
                     ratio: float = 25.0,
                     fastest: Optional[np.ndarray] = None) -> Tuple[float, np.ndarray]:
    """
    Size a release and a gain so that Coulomb friction does not stop the swing.

    The law pulls a joint back with the torque ``kp (A~ e)_j`` at a release ``e``; Coulomb
    friction ``c`` holds a joint whose pull is below ``c``, and takes about ``8 c / tau_j``
    of a swing's energy per cycle. Each joint's pull is raised to at least ``ratio c``
    (the energy-balanced release where it pulls harder), and
    the release solved for it, ``e = A~^-1 tau / kp``; the gain is raised while a joint would
    be displaced more than ``largest``. The coupling through ``A~`` is why it is the torques
    that are sized: a light distal joint's own swing would pull the base joints hard.

    :param loop: The closed loop (its controller model).
    :param q0: The pose [rad].
    :param gain: The law's gain so far [1/s^2].
    :param displacement: The energy-balanced release [rad].
    :param coulomb: The Coulomb friction expected on any joint [N.m].
    :param largest: Largest displacement of any joint the sizing may give (never less than
        the release's own) [rad].
    :param pulled_at: Gain the energy-balanced release's pull is taken at; default:
        ``gain`` [1/s^2].
    :param ratio: Least pull of any joint, in Coulomb frictions [-].
    :param fastest: Each joint's fastest swing allowed [rad/s], or None: a joint whose
        release would swing faster, at about ``sqrt(kp) |e_j|``, is released less, and
        pulled less than ``ratio c`` (a light wrist: a Panda's joint 7 was released by
        0.25 rad at kp 800, and swung at 7.5 rad/s against its 2.61 rad/s limit).
    :return: (the gain [1/s^2], the displacement [rad]).
    """
    mass = loop.controller.mass_matrix(q0)
    if coulomb <= 0.0:
        if fastest is None:
            return gain, displacement
        return gain, _within_velocity(mass, gain * mass @ displacement, gain, fastest)
    largest = max(largest, float(np.abs(displacement).max()))
    pull = (gain if pulled_at is None else pulled_at) * mass @ displacement
    signs = np.where(pull < 0.0, -1.0, 1.0)
    pull = signs * np.maximum(np.abs(pull), ratio * coulomb)
    # A stiffer law narrows the swing for the same pull, and lowers the velocity cap
    # sqrt(kp) |e_j| <= fastest_j with it: a few rounds settle both.
    for _ in range(RAISES):
        release = _within_velocity(mass, pull, gain, fastest)
        widest = float(np.abs(release).max())
        if widest <= largest * (1.0 + 1e-9):
            break
        # The same pull from a stiffer law: a narrower swing.
        gain *= widest / largest
    return gain, _within_velocity(mass, pull, gain, fastest)


def _within_velocity(mass: np.ndarray, pull: np.ndarray, gain: float,
                     fastest: Optional[np.ndarray]) -> np.ndarray:
    """
    Solve the release for the pulls, no joint released to a swing faster than ``fastest``.

    On the prior a law's swing is decoupled (``kp A~`` about the pose), each joint at most
    ``sqrt(kp) |e_j|`` fast; the coupling a wrong model, friction or the delay adds is what
    the check of the predicted swings is for. A joint beyond its cap is released at the cap,
    and the other joints' releases solved again for their own pulls, so that they keep them.

    :param mass: The controller model's inertia at the pose [kg.m^2].
    :param pull: The torque each joint is to be pulled back with at the release [N.m].
    :param gain: The law's gain [1/s^2].
    :param fastest: Each joint's fastest swing allowed [rad/s], or None.
    :return: The release [rad].
    """
    release = np.linalg.solve(mass, pull) / gain
    if fastest is None:
        return release
    cap = np.asarray(fastest, dtype=float) / math.sqrt(gain)
    fixed = np.zeros(len(release), dtype=bool)
    for _ in range(len(release)):
        over = ~fixed & (np.abs(release) > cap)
        if not over.any():
            break
        fixed |= over
        at_cap = np.where(fixed, np.sign(release) * cap, 0.0)
        free = ~fixed
        release = at_cap.copy()
        if free.any():
            release[free] = np.linalg.solve(mass[np.ix_(free, free)],
                                            pull[free] / gain
                                            - mass[np.ix_(free, fixed)] @ at_cap[fixed])
    return release


#: Share of each velocity limit a swing on an arm within the prior's uncertainty may reach:
#: below the controller's velocity guard (0.95 of the limit by default), so that a plausible
#: truth is not stopped by it.
GUARDED_SHARE = 0.9


#: Against a swing predicted ``ratio`` times too fast, the law is made ``ratio / NARROWING``
#: times stiffer and the release narrower, so that the release's share of the swing slows by
#: about ``NARROWING / ratio`` and the centre offset's by its square root (friction and the
#: coupling make neither quite linear). Sized against friction, the same pulls from the
#: stiffer law are a release narrower by that factor already, and it is narrowed by its
#: square root more: the pulls fall by that square root, and a swing lasts less against
#: friction [-].
NARROWING = 0.9

#: Most a law is made stiffer in one round against a swing too fast [-].
STIFFEST_ROUND = 4.0


@dataclass
class _Pending:
    """
    A candidate pose while its law is made stiffer and its release narrower.

    :ivar k: Its index among the draws.
    :ivar q0: The pose [rad].
    :ivar balanced: Its release displacement before friction and speed narrow it [rad].
    :ivar gain: Its law's gain now [1/s^2].
    :ivar first_gain: The gain it was drawn with [1/s^2].
    :ivar narrowing: The share of the release left by slowing it for the velocity limits [-].
    """

    k: int
    q0: np.ndarray
    balanced: np.ndarray
    gain: float
    first_gain: float
    narrowing: float = 1.0


#: Candidates drawn at most, in multiples of ``candidates``, while too few are admissible.
EXTRA_DRAWS = 3

#: Candidates judged together per worker once the first draws left too few admissible: on
#: the iiwa, which needs most of its extra draws, batches of 2 took the plan 29 s, of 8 24 s.
EXTRA_BATCH = 8


def release_displacement(loop: ClosedLoop, q0: np.ndarray, amplitude: float,
                         signs: np.ndarray) -> np.ndarray:
    """
    Give a release displacement that puts about the same energy into every joint.

    The law's stiffness is ``kp A~``, so a swing keeps ``e^T A~ e`` (near the pose) and a
    light joint can take up the energy the heavy ones were released with: a joint of
    inertia ``A~_jj`` is displaced by ``amplitude sqrt(min_k A~_kk / A~_jj)``, which bounds
    every joint's swing near ``sqrt(n) amplitude``.

    :param loop: The closed loop (its controller model).
    :param q0: The pose [rad].
    :param amplitude: Displacement of the lightest joint [rad].
    :param signs: +-1 per joint.
    :return: The displacement [rad].
    """
    inertia = np.diag(loop.controller.mass_matrix(q0))
    return amplitude * np.sqrt(inertia.min() / inertia) * np.asarray(signs, dtype=float)


def planned_friction(experiment: PoseExperiment) -> np.ndarray:
    """
    Give the friction a candidate is predicted with.

    None, for a law that compensates none: the prediction is then the longest swing.
    A compensating law is predicted on an arm with the friction it compensates: on an arm
    without, the compensation would be a negative friction that pumps the swing up.

    :param experiment: The candidate.
    :return: Viscous then Coulomb friction per joint ([N.m.s/rad], [N.m]).
    """
    n = len(experiment.q0)
    return np.concatenate([np.zeros(n), np.full(n, experiment.coulomb)])


class Overspeed(str):
    """
    A candidate's refusal for a predicted swing beyond a velocity limit, and by how much.

    :ivar ratio: The fastest predicted swing over what its limit's share allows, the worst
        over the prior and the arms within its uncertainty [-].
    """

    ratio: float

    def __new__(cls, reason: str, ratio: float) -> 'Overspeed':
        """Give the reason, which remembers its ratio."""
        refusal = super().__new__(cls, reason)
        refusal.ratio = ratio
        return refusal

    def __getnewargs__(self) -> Tuple[str, float]:
        """Give what makes it again, as the planning workers send it back."""
        return str(self), self.ratio


def admissible(loop: ClosedLoop, experiments: Sequence[PoseExperiment],
               settings: PlanSettings, names: Sequence[str], dt: float,
               perturbed: Sequence[Tuple[pin.Model, pin.Data]] = ()
               ) -> List[Tuple[Optional[str], Optional[Record]]]:
    """
    Check candidates on the prior and on arms the prior may be wrong about; predict records.

    :param loop: The closed loop; its candidate must be the prior.
    :param experiments: The candidates (one plan's: the same friction compensated).
    :param settings: The plan settings.
    :param names: Joint names, for the reasons.
    :param dt: Time step [s].
    :param perturbed: Arms within the prior's uncertainty (:meth:`.ClosedLoop.plant_of`): a
        candidate is refused if one of them falls.
    :return: Per candidate, (None, the predicted record) if admissible, else (the reason,
        None).
    """
    controller, limits = loop.controller, loop.limits
    answers: List[Tuple[Optional[str], Optional[Record]]] = []
    swinging = []
    for experiment in experiments:
        spread = stiffness_spread(loop, experiment.q0, settings.prior_uncertainty)
        zeros = np.zeros(len(experiment.q0))
        tau = control_torque(controller, experiment.config(), experiment.start, zeros,
                             experiment.q0, np.full(len(zeros), np.inf))
        share = np.abs(tau) / (settings.torque_share * limits)
        reason = None
        if math.sqrt(experiment.kp) * dt > settings.stiffest:
            reason = (f'kp {experiment.kp:.3g} 1/s^2 is too stiff for a {1.0 / dt:.4g} Hz '
                      f'interface (omega dt above {settings.stiffest})')
        elif experiment.kp < 2.0 * spread:
            reason = (f'kp {experiment.kp:.3g} 1/s^2 does not beat twice the gravity '
                      f'stiffness the prior may have wrong ({spread:.3g} 1/s^2)')
        elif share.max() > 1.0:
            worst = int(np.argmax(share))
            reason = (f'the release needs {abs(tau[worst]):.3g} N.m on {names[worst]}, above '
                      f'{settings.torque_share:.0%} of its {limits[worst]:.3g} N.m limit')
        else:
            swinging.append(len(answers))
        answers.append((reason, None))
    if not swinging:
        return answers
    # Every candidate on the prior and on every perturbed arm, side by side.
    arms = [(loop.plant, loop.data)] + list(perturbed)
    shots, plants = [], []
    for i in swinging:
        experiment = experiments[i]
        shot = Shot(experiment, np.asarray(experiment.start, dtype=float),
                    np.zeros(len(experiment.q0)), int(round(experiment.duration / dt)))
        shots += [shot] * len(arms)
        plants += arms
    with np.errstate(all='ignore'):
        trajectories = loop.run_many(shots, dt, planned_friction(experiments[swinging[0]]),
                                     delay=settings.delay, plants=plants)
    for k, i in enumerate(swinging):
        own = trajectories[k * len(arms):(k + 1) * len(arms)]
        answers[i] = _swing_check(loop, experiments[i], settings, names, dt, own[0], own[1:])
    return answers


def _swing_check(loop: ClosedLoop, experiment: PoseExperiment, settings: PlanSettings,
                 names: Sequence[str], dt: float, trajectory, others: Sequence
                 ) -> Tuple[Optional[str], Optional[Record]]:
    """Judge a candidate's predicted swing on the prior and on the perturbed arms."""
    if trajectory.saturated:
        return 'the predicted swing saturates an effort limit', None
    excursion = np.abs(trajectory.q - experiment.q0).max(axis=0)
    # The truth may swing further than the prior: half the fall limit is the most planned.
    if excursion.max() > 0.5 * settings.fall_limit:
        worst = int(np.argmax(excursion))
        return (f'the predicted swing of {names[worst]} reaches {excursion[worst]:.3g} rad, '
                f'beyond half the fall limit {settings.fall_limit} rad'), None
    lower = loop.plant.lowerPositionLimit
    upper = loop.plant.upperPositionLimit
    reach = 2.0 * (trajectory.q - experiment.q0)
    outside = (experiment.q0 + reach < lower) | (experiment.q0 + reach > upper)
    if outside.any():
        worst = int(np.argmax(outside.any(axis=0)))
        return (f'twice the predicted swing leaves the joint limits of {names[worst]}'), None
    for other in others:
        excursion = np.abs(other.q - experiment.q0).max(axis=0)
        if not np.all(np.isfinite(excursion)) or excursion.max() > settings.fall_limit:
            worst = int(np.argmax(np.nan_to_num(excursion, nan=np.inf)))
            return f'{names[worst]} falls on an arm within the prior uncertainty', None
    if settings.velocity_limits is not None:
        limits = np.asarray(settings.velocity_limits, dtype=float)
        # The first swing too fast names the cause (the prior's own before the others'); the
        # worst says how much slower the swings must be.
        worst_ratio, refusal = 1.0, None
        for swing, share, which in [(trajectory, settings.velocity_share, 'predicted swing')] \
                + [(other, GUARDED_SHARE, 'swing on an arm within the prior uncertainty')
                   for other in others]:
            ratio = np.abs(swing.dq).max(axis=0) / (share * limits)
            worst = int(np.argmax(ratio))
            if ratio[worst] > 1.0 and refusal is None:
                refusal = (f'the {which} of {names[worst]} reaches '
                           f'{ratio[worst] * share * limits[worst]:.3g} rad/s, above '
                           f'{share:.0%} of its {limits[worst]:.3g} rad/s velocity limit')
            worst_ratio = max(worst_ratio, float(ratio[worst]))
        if refusal is not None:
            return Overspeed(refusal, worst_ratio), None
    t = dt * np.arange(len(trajectory.q))
    return None, Record(experiment, t, trajectory.q, trajectory.dq)


def perturbed_arms(loop: ClosedLoop, x_prior: np.ndarray, settings: PlanSettings,
                   rng: np.random.Generator) -> List[np.ndarray]:
    """
    Draw the arms the prior may be wrong about, about ``x_prior``, that candidates must hold.

    :param loop: The closed loop (its prior and scales).
    :param x_prior: Base parameters (a re-plan's: what the records taught), then frictions.
    :param settings: The plan settings (``robustness`` arms, ``prior_uncertainty``).
    :param rng: The draws' generator.
    :return: Per arm, its base parameters then zero frictions.
    """
    n, nb = loop.dof, len(loop.base.names)
    shift = x_prior[:nb] - loop.base.of(loop.prior)
    perturbed = []
    for _ in range(settings.robustness):
        # Each link scaled, and its centre of mass moved by up to prior_uncertainty of the
        # link's reach, in a random direction.
        factors = 1.0 + settings.prior_uncertainty * rng.uniform(-1.0, 1.0, n)
        theta = loop.prior * np.concatenate([np.repeat(factors, 10), factors])
        for j in range(n):
            direction = rng.standard_normal(3)
            shift = 0.5 * settings.prior_uncertainty * loop.scales[10 * j + 1]
            theta[10 * j + 1:10 * j + 4] += shift * direction / np.linalg.norm(direction)
        perturbed.append(np.concatenate([loop.base.of(theta) + shift, np.zeros(n)]))
    return perturbed


def plan_experiments(loop: ClosedLoop, x_prior: np.ndarray, prior_std: np.ndarray,
                     names: Sequence[str], dt: float,
                     settings: PlanSettings = PlanSettings(),
                     required: Optional[np.ndarray] = None,
                     determined_ratio: float = 0.1,
                     known: Optional[np.ndarray] = None, fewest: int = 0) -> Plan:
    """
    Choose the experiments: admissible candidates, greedily for ``log det`` of the information.

    :param loop: The closed loop (the controller's law on the prior).
    :param x_prior: Prior base parameters then frictions.
    :param prior_std: Prior standard deviation of each unknown.
    :param names: Joint names, for the reasons.
    :param dt: Time step [s].
    :param settings: The plan settings.
    :param required: Unknowns the plan must determine (a mask); default: none required.
    :param determined_ratio: Determined means a predicted standard deviation below this
        share of the prior's [-].
    :param known: Information the records so far carry (``J^T J / expected_noise^2``), for
        a re-plan: the candidates are then chosen to add to it, checked on ``x_prior`` (what
        the records taught) and on arms about it.
    :param fewest: Fewest admissible candidates a plan takes when fewer than
        ``settings.experiments`` are (then all of them); default: that many.
    :return: The plan.
    :raises PlanningError: If too few candidates are admissible, or a required unknown stays
        undetermined.
    """
    settings.validated()
    rng = np.random.default_rng(settings.seed)
    lower, upper = usable_range(loop.plant, settings.margin)
    room = upper - lower
    if np.any(room < 2.0 * settings.amplitude):
        worst = int(np.argmin(room))
        raise PlanningError(
            f'the joint limits of {names[worst]} leave {max(room[worst], 0.0):.3g} rad after '
            f'the {settings.margin:.0%} margins: no room for a +-{settings.amplitude} rad '
            'swing')
    nb = len(loop.base.names)
    loop.set_candidate(x_prior[:nb])
    kp = settings.omega ** 2
    sigma2 = settings.expected_noise ** 2
    prior_information = np.diag(1.0 / np.asarray(prior_std) ** 2)
    n = len(lower)
    perturbed = perturbed_arms(loop, x_prior, settings, rng)
    compensated = settings.coulomb if settings.compensate else 0.0
    ratio = settings.compensated_ratio if compensated > 0.0 else settings.friction_ratio
    context = _Candidates(settings, tuple(perturbed), x_prior, tuple(names), dt, kp, ratio,
                          compensated, sigma2)
    count = settings.workers or default_workers(loop.dof)
    workers = LoopWorkers(loop, context, count) if count > 1 else None
    pool: List[Tuple[PoseExperiment, np.ndarray]] = []
    rejected = {}
    drawn = 0
    try:
        while drawn < EXTRA_DRAWS * settings.candidates:
            # The first draws, then more only while too few are admissible: a heavy arm
            # near its effort limits may need more poses tried. The poses are drawn in
            # batches (judged side by side, and in the workers), but taken one by one as if
            # drawn so: a batch may judge a few more than are taken. No draw past the last
            # one the poses were ever drawn up to.
            size = min(settings.candidates if not drawn else EXTRA_BATCH * max(count, 1),
                       EXTRA_DRAWS * settings.candidates - drawn)
            draws = []
            for k in range(drawn, drawn + size):
                q0 = rng.uniform(lower + settings.amplitude, upper - settings.amplitude)
                draws.append((k, q0, rng.choice([-1.0, 1.0], n)))
            results = (workers.shares(evaluate_candidates, draws) if workers is not None
                       else evaluate_candidates(loop, context, draws))
            enough = False
            for (k, _, _), (experiment, found) in zip(draws, results):
                if k >= settings.candidates and len(pool) >= settings.experiments:
                    enough = True
                    break
                drawn = k + 1
                if experiment is not None:
                    pool.append((experiment, found))
                    continue
                # Reasons differ in their numbers only: count them by their words, and
                # keep the first one whole.
                key = ' '.join(w for w in found.split() if not any(c.isdigit() for c in w))
                seen, first = rejected.get(key, (0, found))
                rejected[key] = (seen + 1, first)
            if enough or len(pool) >= settings.experiments:
                break
    finally:
        if workers is not None:
            workers.close()
    reasons = tuple(sorted(((first, count) for count, first in rejected.values()),
                           key=lambda item: -item[1]))
    if fewest and fewest <= len(pool) < settings.experiments:
        settings = replace(settings, experiments=len(pool))
    if len(pool) < settings.experiments:
        detail = '; '.join(f'{count} x {reason}' + (' (the first of them)' if count > 1 else '')
                           for reason, count in reasons)
        raise PlanningError(f'only {len(pool)} of {drawn} candidate poses are '
                            f'admissible, {settings.experiments} needed: {detail}')
    chosen: List[int] = []
    total = prior_information + (0.0 if known is None else known)
    for _ in range(settings.experiments):
        best, best_gain = -1, -math.inf
        for i, (_, hessian) in enumerate(pool):
            if i in chosen:
                continue
            gain = np.linalg.slogdet(total + hessian)[1]
            if gain > best_gain:
                best, best_gain = i, gain
        chosen.append(best)
        total = total + pool[best][1]
    data = total - prior_information
    scale = np.asarray(prior_std)
    scaled = data * np.outer(scale, scale)
    if not np.all(np.isfinite(scaled)):
        # A candidate arm whose replays overflow (a fit of few records gone far off) gives
        # no information to plan with; numpy would fail without saying why.
        raise PlanningError('the predicted information is not finite: the replays overflow '
                            'on the arm planned for')
    eigenvalues = np.linalg.eigvalsh(scaled)
    rank = int(np.sum(eigenvalues > 1e-10 * eigenvalues.max()))
    condition = float(eigenvalues.max() / max(eigenvalues.min(), 1e-300))
    predicted_std = np.sqrt(np.diag(np.linalg.inv(total)))
    undetermined = predicted_std >= determined_ratio * scale
    if required is not None and np.any(undetermined & required):
        missing = [loop.base.names[i] if i < nb
                   else f'friction {names[(i - nb) % len(names)]}'
                   for i in np.flatnonzero(undetermined & required)]
        raise PlanningError(f'{settings.experiments} experiments leave '
                            + ', '.join(missing) + ' undetermined: plan more experiments '
                            'or longer records')
    rest = sorted((i for i in range(len(pool)) if i not in chosen),
                  key=lambda i: -np.linalg.slogdet(total + pool[i][1])[1])
    predicted_std.setflags(write=False)
    return Plan(experiments=tuple(_relabel(pool[i][0], k) for k, i in enumerate(chosen)),
                reserve=tuple(pool[i][0] for i in rest), rank=rank, condition=condition,
                predicted_std=predicted_std, rejected=reasons, settings=settings)


@dataclass(frozen=True, eq=False)
class _Candidates:
    """What judging a candidate pose needs beside the loop (sent to each worker once)."""

    settings: PlanSettings
    perturbed: Tuple[np.ndarray, ...]
    x_prior: np.ndarray
    names: Tuple[str, ...]
    dt: float
    kp: float
    ratio: float
    compensated: float
    sigma2: float


def evaluate_candidates(loop: ClosedLoop, context: _Candidates, draws: Sequence[tuple]
                        ) -> List[Tuple[Optional[PoseExperiment], object]]:
    """
    Judge candidate poses: size each one's release and gain, check it, give its information.

    The candidates are judged side by side (their replays in one :meth:`.ClosedLoop.run_many`
    per round); each gets the answer it would get alone.

    :param loop: The closed loop; its candidate is the prior, and is again on return.
    :param context: The plan's settings and what every candidate shares.
    :param draws: Per candidate, its number (from 0), pose [rad] and the sign of each
        joint's release [-].
    :return: Per candidate, (the experiment, its information matrix) if admissible, else
        (None, the reason).
    """
    settings, dt, names = context.settings, context.dt, context.names
    nb = len(loop.base.names)
    perturbed = [loop.plant_of(x[:nb]) for x in context.perturbed]
    # Sized at 3/4 of the share the check allows: on the prior a swing is decoupled and
    # starts at sqrt(kp) |e_j|, but the command held over each step pumps energy into it (a
    # 3 s swing at kp 300 and 1 kHz grows by 40 %). On the Panda, sized at 1/2, the mass
    # matrix came out 3.0e-3 off without the reset; at 3/4, 1.7e-3 to 2.3e-3.
    fastest = (None if settings.velocity_limits is None else
               0.75 * settings.velocity_share * np.asarray(settings.velocity_limits, dtype=float))
    pending = []
    for k, q0, signs in draws:
        balanced = release_displacement(loop, q0, settings.amplitude, signs)
        gain = max(context.kp, 2.0 * stiffness_spread(loop, q0, settings.prior_uncertainty),
                   offset_gain(loop, q0, settings.prior_uncertainty
                               * np.abs(loop.controller.gravity(q0)),
                               settings.offset_share * settings.fall_limit))
        pending.append(_Pending(k, q0, balanced, gain, gain))
    answers: List[Optional[tuple]] = [None] * len(draws)
    experiments: List[Optional[PoseExperiment]] = [None] * len(draws)
    predicted: List[Optional[Record]] = [None] * len(draws)
    rows = list(range(len(draws)))
    first_overspeed = {}
    for attempt in range(4):
        for i in rows:
            one = pending[i]
            # A stiffer law against friction: the same pull, a narrower release.
            one.gain, displacement = outlast_friction(
                loop, one.q0, one.gain, one.balanced, settings.coulomb,
                settings.friction_amplitude, one.first_gain, context.ratio, fastest)
            displacement = one.narrowing * displacement
            kv = one.gain * (settings.delay + 0.5) * dt if settings.lag_damping else 0.0
            experiments[i] = PoseExperiment(f'pose {one.k + 1}', one.q0, one.q0 + displacement,
                                            one.gain, settings.duration, settings.fall_limit,
                                            context.compensated, settings.coulomb_velocity,
                                            kv)
        checked = admissible(loop, [experiments[i] for i in rows], settings, names, dt,
                             perturbed)
        again = []
        for i, (reason, record) in zip(rows, checked):
            if reason is not None and 'falls' in reason and attempt < 3:
                # A stiffer law holds an arm the prior has wrong closer to the pose.
                pending[i].gain *= 2.0
                again.append(i)
            elif isinstance(reason, Overspeed) and settings.slow_down and attempt < 3:
                # Too fast a swing has two parts: the release's, about sqrt(kp) e, and the
                # centre's offset on an arm whose gravity the prior has wrong, about
                # |g~ - g| / (sqrt(kp) A~), which only a stiffer law slows. On the iiwa,
                # narrowing the release alone stalled (the wrist still 1.07 times too fast
                # after three rounds), and a stiffer law alone took kp to 5,000 1/s^2.
                stiffer = min(reason.ratio / NARROWING, STIFFEST_ROUND)
                pending[i].gain *= stiffer
                # Sized against friction, the same pulls from a stiffer law are a release that
                # much narrower already; without friction the release stays as wide.
                pending[i].narrowing /= stiffer ** (0.5 if settings.coulomb > 0.0 else 1.5)
                first_overspeed.setdefault(i, reason)
                again.append(i)
            elif reason is not None:
                if i in first_overspeed and not isinstance(reason, Overspeed):
                    # A law made stiffer for a velocity limit may then fail for another
                    # reason, such as an effort limit: both are the cause.
                    reason = f'{first_overspeed[i]}; slowed, {reason}'
                answers[i] = (None, reason)
            else:
                predicted[i] = record
        rows = again
        if not rows:
            break
    kept = [i for i in range(len(draws)) if predicted[i] is not None]
    if kept:
        hessians = information_each(loop, [predicted[i] for i in kept], context.x_prior,
                                    settings.segment, dt, settings.delay)
        for i, hessian in zip(kept, hessians):
            answers[i] = (experiments[i], hessian / context.sigma2)
    # information_each() set the candidate to x_prior again: the next checks see the prior.
    return answers


def _relabel(experiment: PoseExperiment, k: int) -> PoseExperiment:
    return replace(experiment, label=f'pose {k + 1}')
