"""
The pose strategy: plan, run and fit natural oscillations about several poses, for any arm.

One protocol drives it, the same for the identifier node and the benchmark::

    strategy = PoseStrategy(arm)
    while (experiment := strategy.propose()) is not None:
        strategy.tell(run(experiment))      # a Record: what the arm did
    identification = strategy.result()

``propose`` plans every experiment on the first call (:mod:`.planning`; an arm that cannot be
planned is refused there, before anything moves) and hands them out one by one. A fall says
the prior, or the interface's delay the plan assumed, was wrong: the experiments still to run
are planned again from what the records so far taught (a short fit, and the delay their
efforts show); before any record, the next admissible candidate replaces it. ``result``
fits every base parameter and the joint frictions to all records (:mod:`.fit`), with the
loop's period and delay the records show (:mod:`.timing`), says which the records
determined, and maps the estimate to the physically consistent link set nearest to the prior
(:mod:`.consistency`).
"""

from dataclasses import dataclass, field, replace
import math
from typing import Callable, List, Optional, Sequence, Tuple

import numpy as np

from .consistency import ConsistencyReport, physically_consistent
from .experiments import PoseExperiment, Record
from .fit import (fit_records, FitError, FitResult, FitSettings, fitted_traces, information,
                  parameter_scales)
from .planning import (admissible, perturbed_arms, Plan, plan_experiments, PlanningError,
                       PlanSettings)
from .replay import ClosedLoop
from .timing import applied_efforts, effort_reading, estimate_delay, sample_interval
from .validation import Validation, validation_of
from .vendor import estimate_vendor_gravity, VendorEstimate
from ..dynamics.arm import ArmDescription
from ..dynamics.base import base_parameters, BaseParameters, link_scales
from ..dynamics.interface import TorqueInterface
from ..dynamics.model import ArmModel
from ..dynamics.moves import nearest, stated_velocity_limits
from ..exceptions import NatoscError


#: The pull, in Coulomb frictions, a plan falls back to when the settings' cannot be planned.
FALLBACK_RATIO = 15.0

#: Growth exponent over a record, ``omega^2 dt duration / 2``, that one step of command delay
#: may give the gentlest planned law before the interface counts as slow: planned for a step
#: late, with the lag damped away. 0.25 puts the line at 4.2 ms for 3 s at 1 Hz: 1 kHz and
#: 500 Hz interfaces are not slow, 100 Hz ones are (there a step late grows a swing e^0.6
#: and more, stiffer laws e^3 to e^12).
SLOW_GROWTH = 0.25

#: ``omega dt`` of the stiffest law a slow interface's plan tries first on an arm of
#: :data:`SLOW_STIFF_JOINTS` joints or more. Measured at 100 Hz, not derived: stiffer laws
#: made the Panda fall three times (``omega dt`` 0.25 still did), while the planar arms find
#: no plan under it (3-DOF) or a worse one (2-DOF: first moments 1.3e-3 against 5.7e-4).
SLOW_STIFFEST = 0.15
SLOW_STIFF_JOINTS = 4

#: Least share of the planned experiments a plan takes when no more candidates are
#: admissible (it must still determine every gravity parameter).
FEWEST_SHARE = 0.5


@dataclass(frozen=True)
class PoseSettings:
    """
    The pose strategy's settings.

    :ivar plan: How experiments are planned.
    :ivar fit: How records are fitted.
    :ivar max_falls: Falls tolerated before the run is given up.
    :ivar armature: Identify each joint's armature (the rotor's inertia through the gearbox)
        as base parameters; False: the arm file's armatures are known.
    :ivar offsets: Identify each joint's torque offset, which the arm adds to every command
        (after the controller cancelled the arm file's ``torque_offset``); False: none.
    :ivar validation: Experiments whose records are not fitted but predicted, at poses of
        their own; 0: none.
    :ivar interface: What the arm adds to every command (a gravity compensated robot's own
        gravity model, known); None: nothing, the command is the joint torque.
    """

    plan: PlanSettings = field(default_factory=PlanSettings)
    fit: FitSettings = field(default_factory=FitSettings)
    max_falls: int = 2
    armature: bool = False
    offsets: bool = False
    validation: int = 1
    interface: Optional[TorqueInterface] = None


@dataclass(frozen=True, eq=False)
class Identification:
    """
    What the pose strategy found.

    :ivar base: The base parameter set (names, units, projection).
    :ivar prior: The prior's base parameters.
    :ivar fit: The fit (estimate, standard deviations, determined mask, residual).
    :ivar consistency: The physically consistent link set and how it was found.
    :ivar plan: The plan that ran (rank, condition number).
    :ivar records: The records fitted.
    :ivar fitted: Per record, the fit's replay of its pieces: (times [s], positions [rad]),
        NaN rows between pieces.
    :ivar validation: The identified model and the prior on the validation records, or None
        without any.
    :ivar interface: What the arm added to every command (None: nothing).
    :ivar effort_reading: How a gravity compensated arm's efforts read: ``command`` or
        ``measured``; None: a full interface, or no record told.
    :ivar vendor: A gravity compensated robot's own gravity, estimated from its measured
        torques where its model was not given; None: given, or a full interface.
    """

    base: BaseParameters
    prior: np.ndarray
    fit: FitResult
    consistency: ConsistencyReport
    plan: Plan
    records: Tuple[Record, ...]
    fitted: Tuple[Tuple[np.ndarray, np.ndarray], ...] = ()
    validation: Optional[Validation] = None
    interface: Optional[TorqueInterface] = None
    effort_reading: Optional[str] = None
    vendor: Optional[VendorEstimate] = None

    @property
    def theta(self) -> np.ndarray:
        """
        Give the identified model parameters the controller should use.

        :return: 11 per joint (10 per link: [kg], [kg.m], [kg.m^2]; then the armatures
            [kg.m^2]), physically consistent.
        """
        return self.consistency.theta

    @property
    def simulated_seconds(self) -> float:
        """
        Add up the recorded time.

        :return: Seconds of records [s].
        """
        return float(sum(r.t[-1] - r.t[0] for r in self.records))


class PoseStrategy:
    """Natural oscillations about planned poses, fitted for every base parameter."""

    name = 'poses'

    def __init__(self, arm: ArmDescription, settings: PoseSettings = PoseSettings()):
        """
        Build the controller's replica and the unknowns from the prior.

        :param arm: The arm description; its inertials are the prior.
        :param settings: The strategy's settings.
        """
        settings.plan.validated()
        self.arm = arm
        self.settings = settings
        self.controller = ArmModel(arm)
        self.prior_theta = self.controller.prior.copy()
        self.base = base_parameters(self.controller.model, planar=arm.is_planar,
                                    armature=settings.armature)
        self.scales = link_scales(self.controller.model, self.base)
        self.loop = ClosedLoop(self.controller, self.base, arm.effort_limits,
                               self.prior_theta, self.scales, offsets=settings.offsets,
                               interface=settings.interface)
        n = arm.dof
        offsets = n if settings.offsets else 0
        # The expected Coulomb friction is the prior's: the plan was sized for it. An offset
        # left after the controller cancels the arm file's is expected to be none.
        self.x_prior = np.concatenate([self.base.of(self.prior_theta), np.zeros(n),
                                       np.full(n, settings.plan.coulomb), np.zeros(offsets)])
        self.prior_std = np.concatenate([
            settings.plan.prior_uncertainty * parameter_scales(self.loop, self.scales),
            np.full(n, settings.fit.friction_scale), np.full(n, settings.fit.coulomb_scale),
            np.full(offsets, settings.fit.offset_scale)])
        # Every base parameter that acts in gravity must be determined: gravity errors are
        # what a gain never compensates (paper section V).
        self.required = np.concatenate([self.base.gravity,
                                        np.zeros(2 * n + offsets, dtype=bool)])
        self.plan: Optional[Plan] = None
        self.records: List[Record] = []
        #: A fall after the first record: the experiments left are planned again.
        self.replan_due = False
        self.fell_records: List[Record] = []
        #: The validation experiments' records (not fitted), and those that fell.
        self.validation_records: List[Record] = []
        self.validation_fell: List[Record] = []
        self._queue: List[PoseExperiment] = []
        self._reserve: List[PoseExperiment] = []
        self._validation: List[PoseExperiment] = []
        #: How a gravity compensated arm's efforts read (``command`` or ``measured``), once
        #: a record told; None: not yet, or a full interface.
        self.effort_reading: Optional[str] = None
        #: An unknown vendor model's gravity, as the records' measured torques tell it.
        self.vendor: Optional[VendorEstimate] = None
        #: The records kept as reported before the reading was known (by id).
        self._unread: set = set()

    @property
    def falls(self) -> int:
        """
        Count the records that fell.

        :return: The count.
        """
        return len(self.fell_records)

    @property
    def fallen(self) -> List[str]:
        """
        Name the experiments that fell.

        :return: Their labels and how each fell, in order.
        """
        return [f'{r.experiment.label}: {r.fall(self.arm.joint_names)}'
                for r in self.fell_records]

    @property
    def plan_settings(self) -> PlanSettings:
        """
        Give the settings the plan was made with (a fallback's, a slow interface's).

        :return: The plan's settings, or the strategy's before the plan.
        """
        made = self.plan.settings if self.plan is not None else None
        return made or self.settings.plan

    def planned(self) -> Plan:
        """
        Plan the experiments (once).

        :return: The plan.
        :raises PlanningError: If the arm cannot be planned for, with the reason.
        """
        if self.plan is None:
            settings = slow_interface(self.settings.plan, self.arm.time_step, self.arm.dof)
            stated = stated_velocity_limits(self.arm)
            if settings.velocity_limits is None and stated is not None:
                # The swings stay within the velocity limits the arm states.
                settings = replace(settings, velocity_limits=tuple(stated.tolist()))
            fallbacks = []
            if settings.coulomb > 0.0 and not settings.compensate:
                # An arm near its effort limits may not give every joint the pull that keeps
                # a swing long against friction: a shorter swing still identifies. A light
                # wrist may need so stiff a law for it that its swing leaves the fall limit:
                # a law that compensates the friction needs a small pull only.
                if settings.friction_ratio > FALLBACK_RATIO:
                    fallbacks.append(replace(settings, friction_ratio=FALLBACK_RATIO))
                fallbacks.append(replace(settings, compensate=True))
            attempts = [settings] + fallbacks
            if math.isfinite(settings.stiffest):
                attempts += [replace(a, stiffest=math.inf) for a in attempts]
            if not settings.lag_damping:
                # A slow interface's late command pumps the swings up beyond the fall limit:
                # a law that damps the lag away holds them.
                damped = [replace(a, lag_damping=True) for a in attempts]
                # Within stated velocity limits the damped laws come first: on the Panda every
                # undamped one was refused (its wrist too fast on an arm within the prior's
                # uncertainty), after 20 s of candidates each.
                attempts = (damped + attempts if settings.velocity_limits is not None
                            else attempts + damped)
            if settings.velocity_limits is not None and not settings.slow_down:
                # Swings too fast for the limits slowed rather than refused, right after the
                # first attempt: the iiwa's wrist, on arms within the prior's uncertainty,
                # left 1 candidate in 72 to every attempt, and got its 8 poses so. Not first:
                # on the Panda, whose first attempt has a plan, the slowed candidates changed
                # one pose, and two Franka-like runs came out 5.0e-3 and 1.5e-2 in mass matrix
                # against 2.4e-3 to 3.9e-3 in four runs without them.
                attempts = ([attempts[0], replace(attempts[0], slow_down=True)] + attempts[1:]
                            + [replace(a, slow_down=True) for a in attempts[1:]])
            # As few as half the experiments, where no more candidates are admissible, if
            # those still determine what is required.
            plan = self._first_plan(attempts, math.ceil(FEWEST_SHARE * settings.experiments))
            # Validation poses are admissible candidates the plan did not choose: poses of
            # their own, planned not to fall like the others.
            count = min(self.settings.validation, len(plan.reserve))
            chosen = list(plan.reserve[:count]) + self._mirrored(
                plan, self.settings.validation - count)
            validation = tuple(replace(e, label=f'validation {k + 1}')
                               for k, e in enumerate(chosen))
            self.adopt(replace(plan, reserve=plan.reserve[count:], validation=validation))
        return self.plan

    def _mirrored(self, plan: Plan, count: int) -> List[PoseExperiment]:
        """
        Give validation experiments where no candidate is left: planned poses, mirrored.

        An arm with few admissible poses leaves no candidate unchosen; the record of a
        release mirrored about a planned pose (``2 q0 - start``) was still never fitted. Each
        is checked as the plan checked its candidates, on the prior and on arms within the
        prior's uncertainty.

        :param plan: The plan.
        :param count: How many are wanted.
        :return: Up to ``count`` admissible ones, from the plan's first experiments on.
        """
        if count <= 0:
            return []
        settings = plan.settings or self.settings.plan
        nb = len(self.base.names)
        self.loop.set_candidate(self.x_prior[:nb])
        arms = perturbed_arms(self.loop, self.x_prior, settings,
                              np.random.default_rng(settings.seed + 1))
        plants = [self.loop.plant_of(x[:nb]) for x in arms]
        mirrored = [replace(e, start=2.0 * e.q0 - e.start) for e in plan.experiments]
        answers = admissible(self.loop, mirrored, settings, self.arm.joint_names,
                             self.arm.time_step, plants)
        return [e for e, (reason, _) in zip(mirrored, answers) if reason is None][:count]

    def _first_plan(self, attempts: Sequence[PlanSettings], fewest: int,
                    x: Optional[np.ndarray] = None, known: Optional[np.ndarray] = None
                    ) -> Plan:
        """Plan with the first attempt that gives a whole plan, else one of ``fewest``."""
        tries = [(a, 0) for a in attempts] + [(a, fewest) for a in attempts]
        for k, (attempt, least) in enumerate(tries):
            try:
                return self._plan(attempt, x, known, fewest=least)
            except PlanningError:
                if k == len(tries) - 1:
                    raise

    def _plan(self, settings: PlanSettings, x: Optional[np.ndarray] = None,
              known: Optional[np.ndarray] = None, fewest: int = 0) -> Plan:
        return plan_experiments(
            self.loop, self.x_prior if x is None else x, self.prior_std, self.arm.joint_names,
            self.arm.time_step, settings, required=self.required,
            determined_ratio=self.settings.fit.determined_ratio, known=known, fewest=fewest)

    def adopt(self, plan: Plan) -> None:
        """
        Take a plan, or a re-plan, made elsewhere (:func:`plan_for`, in another process).

        :param plan: A plan for this arm and these settings.
        :raises NatoscError: If it was made for another number of joints.
        """
        if any(len(e.q0) != self.arm.dof for e in plan.experiments):
            raise NatoscError('the plan is for another arm')
        self.plan = plan
        self._queue = list(plan.experiments[plan.done:])
        self._reserve = list(plan.reserve)
        recorded = {r.experiment.label for r in self.validation_records + self.validation_fell}
        self._validation = [e for e in plan.validation if e.label not in recorded]
        self.replan_due = False

    def propose(self, near: Optional[np.ndarray] = None,
                speed: Optional[np.ndarray] = None) -> Optional[PoseExperiment]:
        """
        Give the next experiment to run: the one whose start is the shortest move away.

        :param near: Where the arm is now [rad]; None: in the plan's order.
        :param speed: Each joint's move velocity, which weighs its travel [rad/s]; default:
            1 rad/s on every joint.
        :return: The experiment, or None when every planned one has a record.
        :raises PlanningError: On the first call, if the arm cannot be planned for; after a
            fall, if the experiments left cannot be planned again.
        """
        self.planned()
        if self.replan_due:
            self.adopt(self.replanned())
        if near is None:
            if not self._queue and self._validation:
                # In the plan's order the validation comes after every fitted experiment.
                self._queue = [self._validation.pop(0)]
        elif self._queue or self._validation:
            # Greedy, nearest first: a real arm spends its time on the moves between poses.
            # A validation pose is one more pose on the way (its fall re-plans nothing).
            every = self._queue + self._validation
            index = nearest([e.start for e in every], near, speed)
            chosen = (self._queue.pop(index) if index < len(self._queue)
                      else self._validation.pop(index - len(self._queue)))
            self._queue.insert(0, chosen)
        if not self._queue:
            return None
        return self._queue[0]

    def replanned(self) -> Plan:
        """
        Plan the experiments still to run again, from what the records so far taught.

        A short fit of the records gives the arm the candidates are checked on (and the
        perturbed arms about it), the efforts of every record so far the interface's delay
        the swings are predicted with; the candidates are chosen to add most to what the
        records already determine. Where that delay leaves too few admissible, a law damping
        the lag away (``lag_damping``) is tried, then the plan's own delay.

        :return: The plan: the experiments recorded, then the new ones (``done`` the first).
        :raises PlanningError: If the experiments left cannot be planned.
        """
        self.planned()
        settings = self.plan_settings
        done = tuple(r.experiment for r in self.records)
        needed = max(settings.experiments - len(done), 1)
        dt = sample_interval(self.records + self.fell_records)
        try:
            delay = self._vendor_delay(self.records + self.fell_records)
        except FitError:
            # Records that cannot tell the robot's gravity yet: the prior stands in for it.
            delay = None
        if delay is None:
            delay, _ = estimate_delay(self.controller, self.loop.limits,
                                      self.records + self.fell_records,
                                      self.settings.fit.most_delay)
        delay = max(delay or 0, settings.delay)
        quick = replace(self.settings.fit, coulomb_widths=self.settings.fit.coulomb_widths[:1])
        learned, known = self.x_prior, None
        if self.records:
            try:
                fit = fit_records(self.loop, self.records, self.x_prior, self.prior_std, dt,
                                  quick, delay=delay)
                learned = np.concatenate([fit.theta_b, fit.drive])
                known = information(self.loop, self.records, learned, settings.segment, dt,
                                    delay, still=quick.still).hessian
                known /= settings.expected_noise ** 2
                if not np.all(np.isfinite(known)):
                    # Seen: a Panda with rotors the prior lacks, three records in, whose
                    # replays overflowed on the fitted arm; its information is no guide.
                    raise FitError('the records so far give no finite information')
            except FitError:
                # Records the fit cannot reproduce teach nothing safe: the prior, and the
                # delay.
                learned, known = self.x_prior, None
        # Poses not drawn before: each fall re-plans once.
        attempts = [replace(settings, experiments=needed, delay=d, lag_damping=damped,
                            seed=settings.seed + 1000 * self.falls)
                    for d in dict.fromkeys((delay, settings.delay))
                    for damped in dict.fromkeys((settings.lag_damping, True))]
        if math.isfinite(settings.stiffest):
            attempts += [replace(a, stiffest=math.inf) for a in attempts]
        try:
            # Fewer experiments than planned, down to one, where no more are admissible: the
            # records so far carry part of what the plan needs.
            new = self._first_plan(attempts, 1, learned, known)
        except PlanningError as err:
            raise PlanningError(f'after {", ".join(self.fallen)} fell, the {needed} '
                                f'experiments left: {err}') from None
        count = len(done) + self.falls
        experiments = tuple(replace(e, label=f'pose {count + k + 1} (re-planned)')
                            for k, e in enumerate(new.experiments))
        return replace(new, experiments=done + experiments, done=len(done),
                       settings=replace(new.settings, experiments=settings.experiments),
                       validation=self.plan.validation)

    def tell(self, record: Record) -> None:
        """
        Hand back what the proposed experiment recorded.

        :param record: The record (``fell`` if the fall guard ended it).
        :raises NatoscError: If the arm fell more than ``max_falls`` times.
        """
        if not self._queue or record.experiment is not self._queue[0]:
            raise NatoscError(f'{record.experiment.label}: not the proposed experiment')
        self._queue.pop(0)
        record = self.applied(record)
        if self.is_validation(record.experiment):
            (self.validation_fell if record.fell else self.validation_records).append(record)
            return
        if not record.fell:
            self.records.append(record)
            return
        self.fell_records.append(record)
        if self.falls > self.settings.max_falls:
            plan = self.plan_settings
            raise NatoscError(
                f'the arm fell {self.falls} times ({", ".join(self.fallen)}), more than '
                f'max_falls {self.settings.max_falls}: the planned swings were predicted to '
                f'stay within the fall limit'
                + (' and the velocity limits' if plan.velocity_limits is not None else '')
                + f' on arms within prior_uncertainty {plan.prior_uncertainty} of the prior, '
                f'with the command {plan.delay} steps late; a prior further off, or an '
                'interface whose delay pumps energy into the swings (a slow one: 10 ms and '
                'more), makes them fall or too fast')
        late = estimate_delay(self.controller, self.loop.limits, [record],
                              self.settings.fit.most_delay)[0]
        if self.records or (late or 0) > self.plan_settings.delay:
            # Something to plan from: what the records taught, or a later command than the
            # plan's swings were predicted with.
            self._queue = []
            self.replan_due = True
            return
        if not self._reserve:
            raise NatoscError(f'{record.experiment.label} fell and no admissible candidate '
                              'is left to replace it')
        replacement = self._reserve.pop(0)
        self._queue.append(replace(replacement,
                                   label=f'{record.experiment.label} (replaced)'))

    def _vendor_delay(self, records: Sequence[Record]) -> Optional[int]:
        """
        Estimate an unknown vendor model's gravity from measured torques, for the replays.

        :param records: The records so far.
        :return: The loop's delay the estimate found [steps]; None where the vendor model
            is known or the interface full (the delay is then the efforts' own).
        :raises FitError: If no record has efforts, or they are the commands.
        """
        interface = self.settings.interface
        if interface is None or not interface.compensates or interface.known:
            return None
        try:
            estimate = estimate_vendor_gravity(self.controller, self.loop.limits, records,
                                               interface, self.settings.fit.most_delay)
        except NatoscError as err:
            raise FitError(str(err)) from None
        if estimate is None:
            raise FitError('the robot adds a gravity model that was not given, and no record '
                           'has efforts to tell it: give vendor_model')
        self.vendor = estimate
        self.effort_reading = 'measured'
        # The replays add the robot's gravity as estimated, not the prior's.
        self.loop.vendor = estimate.interface(interface)
        return estimate.delay

    def applied(self, record: Record) -> Record:
        """
        Make a record's efforts the motors' torque, as the law meant them.

        A gravity compensated arm's commands lack the robot's gravity; the first record that
        can tell says whether its efforts are the commands or the measured torque.

        :param record: The record as the arm reported it.
        :return: The record, efforts the torque the motors applied [N.m].
        """
        interface = self.settings.interface
        if interface is None or not interface.compensates or record.effort is None or \
                not interface.known:
            # An unknown model's efforts are measured torques or nothing (_vendor_delay).
            return record
        if self.effort_reading is None:
            self.effort_reading = effort_reading(self.controller, self.loop.limits, [record],
                                                 interface, self.settings.fit.most_delay)
            if self.effort_reading is None:
                # Too short to tell: kept as reported until a record tells.
                self._unread.add(id(record))
                return record
            self._reread()
        return applied_efforts(record, interface, self.effort_reading)

    def _reread(self) -> None:
        """Make the efforts of the records kept before the reading was known the torque."""
        if not self._unread:
            return
        for kept in (self.records, self.fell_records, self.validation_records,
                     self.validation_fell):
            kept[:] = [applied_efforts(r, self.settings.interface, self.effort_reading)
                       if id(r) in self._unread else r for r in kept]
        self._unread = set()

    def is_validation(self, experiment: PoseExperiment) -> bool:
        """
        Tell whether an experiment is one of the plan's validation experiments.

        :param experiment: The experiment.
        :return: True if its record is predicted, not fitted.
        """
        return self.plan is not None and any(experiment is e for e in self.plan.validation)

    def result(self, progress: Optional[Callable[[int, float], None]] = None
               ) -> Identification:
        """
        Fit every record, and map the estimate to a physically consistent link set.

        :param progress: Called with (iteration, rms [rad]) during the fit.
        :return: The identification.
        :raises FitError: If the records are not reproduced.
        """
        plan = self.planned()
        if not self.records:
            raise FitError('nothing to fit: no record')
        # The records, not the arm file, say how the loop ran: its period and its delay.
        dt = sample_interval(self.records + self.fell_records)
        delay = self._vendor_delay(self.records)
        if delay is None:
            delay, _ = estimate_delay(self.controller, self.loop.limits, self.records,
                                      self.settings.fit.most_delay)
        fit = fit_records(self.loop, self.records, self.x_prior, self.prior_std, dt,
                          self.settings.fit, progress=progress, delay=delay or 0)
        nb = len(self.base.names)
        consistency = physically_consistent(self.base, fit.theta_b, self.prior_theta,
                                            determined=fit.determined[:nb],
                                            scales=self.scales)
        fitted = fitted_traces(self.loop, self.records, fit, dt, self.settings.fit.still)
        return Identification(base=self.base, prior=self.x_prior[:nb].copy(), fit=fit,
                              consistency=consistency, plan=plan,
                              records=tuple(self.records), fitted=fitted,
                              validation=self.validated(
                                  fit, self.base.of(consistency.theta), dt),
                              interface=self.loop.vendor or self.settings.interface,
                              effort_reading=self.effort_reading, vendor=self.vendor)

    def validated(self, fit: FitResult, theta_b: np.ndarray, dt: float
                  ) -> Optional[Validation]:
        """
        Predict the validation records with the identified model and with the prior.

        :param fit: The fit (its frictions, delay and Coulomb width).
        :param theta_b: The identified model's base parameters, as the controller gets them
            (the physically consistent link set's).
        :param dt: The loop's period [s].
        :return: Both predictions, or None without validation records.
        """
        records = self.validation_records
        if not records:
            return None
        nb = len(self.base.names)
        return validation_of(self.loop, records, (theta_b, fit.drive),
                             (self.x_prior[:nb], self.x_prior[nb:]), dt, fit.delay,
                             fit.coulomb_width, self.settings.fit.still)


def slow_interface(settings: PlanSettings, dt: float, dof: int) -> PlanSettings:
    """
    Plan a slow interface's experiments for a command a step late, with the lag damped away.

    A real arm's interface acts a step late or more; at 1 kHz the energy that pumps into a
    swing is less than friction takes, at 100 Hz it makes the swing fall (:data:`SLOW_GROWTH`).

    :param settings: The plan settings.
    :param dt: The interface's period [s].
    :param dof: The arm's joints.
    :return: The settings, with ``delay`` at least 1 and ``lag_damping`` on if the interface
        is slow; laws no stiffer than :data:`SLOW_STIFFEST` on an arm of
        :data:`SLOW_STIFF_JOINTS` joints or more.
    """
    if settings.lag_damping or settings.omega ** 2 * dt * settings.duration / 2.0 <= \
            SLOW_GROWTH:
        return settings
    stiffest = min(settings.stiffest, SLOW_STIFFEST) if dof >= SLOW_STIFF_JOINTS else \
        settings.stiffest
    return replace(settings, delay=max(settings.delay, 1), lag_damping=True, stiffest=stiffest)


def plan_for(arm: ArmDescription, settings: PoseSettings) -> Plan:
    """
    Plan the pose experiments of an arm (a function a worker process can run).

    :param arm: The arm description; its inertials are the prior.
    :param settings: The strategy's settings.
    :return: The plan.
    :raises PlanningError: If the arm cannot be planned for.
    """
    return PoseStrategy(arm, settings).planned()


def replan_for(arm: ArmDescription, settings: PoseSettings, plan: Plan,
               records: Sequence[Record], fell: Sequence[Record]) -> Plan:
    """
    Plan the experiments left after a fall again (a function a worker process can run).

    :param arm: The arm description; its inertials are the prior.
    :param settings: The strategy's settings.
    :param plan: The plan that ran so far.
    :param records: The records that did not fall.
    :param fell: The records that fell.
    :return: The re-plan (:meth:`PoseStrategy.replanned`).
    :raises PlanningError: If the experiments left cannot be planned.
    """
    strategy = PoseStrategy(arm, settings)
    strategy.adopt(plan)
    strategy.records = list(records)
    strategy.fell_records = list(fell)
    return strategy.replanned()


def identify_records(arm: ArmDescription, settings: PoseSettings, plan: Plan,
                     records: Sequence[Record], validation: Sequence[Record] = (),
                     effort_reading: Optional[str] = None) -> Identification:
    """
    Fit records of a plan (a function a worker process can run).

    :param arm: The arm description; its inertials are the prior.
    :param settings: The strategy's settings.
    :param plan: The plan the records ran.
    :param records: The records that did not fall.
    :param validation: The validation records that did not fall (predicted, not fitted).
    :param effort_reading: How a gravity compensated arm's efforts read, which the records'
        efforts were made the motors' torque by (:meth:`PoseStrategy.applied`), reported only.
    :return: The identification.
    :raises FitError: If the records are not reproduced.
    """
    strategy = PoseStrategy(arm, settings)
    strategy.effort_reading = effort_reading
    strategy.adopt(plan)
    strategy.records = list(records)
    strategy.validation_records = list(validation)
    return strategy.result()


def applied_records(arm: ArmDescription, settings: PoseSettings, records: Sequence[Record]
                    ) -> Tuple[List[Record], Optional[str]]:
    """
    Make records' efforts the motors' torque, as :meth:`PoseStrategy.tell` does one by one.

    :param arm: The arm description (the law's model).
    :param settings: The strategy's settings (their interface).
    :param records: The records as the arm reported them.
    :return: The records, and how the efforts read (None: a full interface, or no record
        could tell).
    """
    interface = settings.interface
    if interface is None or not interface.compensates or not interface.known:
        return list(records), None
    strategy = PoseStrategy(arm, settings)
    reading = effort_reading(strategy.controller, strategy.loop.limits, records, interface,
                             settings.fit.most_delay)
    return [applied_efforts(r, interface, reading or 'measured') for r in records], reading
