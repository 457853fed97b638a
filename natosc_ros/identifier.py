"""
The identifier node: runs the paper's experiments through the controller, measures, decides.

Each experiment places the arm at the initial displacement with the controller's ``hold``
mode (as on a real arm; on the simulator ``/sim/reset`` then puts it there exactly, at rest),
switches the controller to the experiment's mode and factors, records the joint states for a
number of updates, and measures the oscillation. Services start a stage; a stage never
blocks the executor: every wait is an ``await`` in a coroutine callback.
"""

from concurrent.futures import ProcessPoolExecutor
import math
import multiprocessing
from pathlib import Path
import signal
import threading
import time
import traceback
from typing import List, Optional

from natosc_ros.core.oscillation import analyse
import numpy as np
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from . import identifier_parameters
from .arm_client import Aborted, ArmClient, DISCOVERY_TIMEOUT, StageError
from .core import default_initial_positions, find_config, load_arm, NatoscError
from .core.identification.experiments import PoseExperiment, Record
from .core.identification.report import summary_table
from .core.identification.strategy import (Identification, identify_records, plan_for,
                                           PoseStrategy)
from .core.model import Factors
from .core.model_strategy import Experiment, ModelIdentification, StrategyError
from .core.results import (append_jsonl, new_run_directory, plot_sweep, plot_trace, to_json,
                           write_trace)
from .core.strategy import PaperGravitySearch, PaperInertiaSearch, Trial
from .identified_files import write_model_results, write_paper_results, write_pose_results
from .node_tools import run_node, warn_unknown_parameters
from .recorder import StateRecorder

STAGES = ('gravity', 'inertia')


class IdentifierNode(Node):
    """Orchestrates the identification experiments over ROS 2."""

    def __init__(self, **kwargs):
        """
        Declare the parameters and offer the services.

        :param kwargs: Forwarded to :class:`rclpy.node.Node`.
        :raises NatoscError: If the arm or a parameter is invalid.
        """
        super().__init__('identifier', **kwargs)
        try:
            self._setup()
        except Exception:
            self.destroy_node()
            raise

    def destroy_node(self) -> None:
        """Stop the worker process, then destroy the node."""
        worker = getattr(self, '_worker', None)
        if worker is not None:
            worker.shutdown(wait=False, cancel_futures=True)
            self._worker = None
        super().destroy_node()

    def _setup(self) -> None:
        identifier_parameters.declare(self)
        p = self.get_parameter
        self.arm = load_arm(find_config(p('arm').value))
        n = self.arm.dof
        self.displacement = self._vector('displacement', default_initial_positions(n))
        self.center = self._vector('center', np.zeros(n))
        self.gravity_factors = self._vector('gravity_factors', np.ones(n))
        self.inertia_factors = np.ones(n)
        self.stage: Optional[str] = None
        self.experiments_done = 0
        self._abort = False
        self._stage_count = 0
        self.recorder = StateRecorder(self.arm.joint_names, self.get_logger())
        self._last_trace = None
        self._strategy: Optional[ModelIdentification] = None
        self._identification: Optional[Identification] = None
        self._worker: Optional[ProcessPoolExecutor] = None
        strategies = identifier_parameters.STRATEGIES
        if self.get_parameter('strategy').value not in strategies:
            raise NatoscError(f'strategy must be one of {strategies}, got '
                              f'{self.get_parameter("strategy").value!r}')
        identifier_parameters.model_settings(self).validated()
        identifier_parameters.pose_settings(self).plan.validated()

        group = self._group = ReentrantCallbackGroup()
        controller = p('controller').value
        sim = p('sim_node').value
        self.client = ArmClient(self, controller, sim, group, lambda: self._abort)
        self.experiment_publisher = self.create_publisher(String, '~/experiments', 100)
        self.event_subscription = self.create_subscription(
            String, f'/{controller}/events', self.recorder.on_controller_event,
            QoSProfile(depth=20, durability=DurabilityPolicy.TRANSIENT_LOCAL),
            callback_group=group)
        self.state_subscription = self.create_subscription(
            JointState, '/joint_states', self.recorder.on_joint_state, 1000,
            callback_group=group)
        self.stage_services = [
            self.create_service(Trigger, '~/identify_gravity', self._on_identify_gravity,
                                callback_group=group),
            self.create_service(Trigger, '~/identify_inertia', self._on_identify_inertia,
                                callback_group=group),
            self.create_service(Trigger, '~/identify', self._on_identify, callback_group=group),
            self.create_service(Trigger, '~/sweep', self._on_sweep, callback_group=group),
            self.create_service(Trigger, '~/abort', self._on_abort, callback_group=group),
        ]
        self.timer = self.create_timer(0.5, self._on_watchdog_timer, callback_group=group)
        warn_unknown_parameters(self)
        self.get_logger().info(f'arm {self.arm.name!r}, controller /{controller}, '
                               f'placement: hold{" + /" + sim + "/reset" if sim else ""}')

    def _vector(self, name: str, default: np.ndarray) -> np.ndarray:
        value = identifier_parameters.array(self, name)
        if not value:
            return np.array(default, dtype=float)
        array = np.array(value, dtype=float)
        if array.shape != (self.arm.dof,) or not np.all(np.isfinite(array)):
            raise NatoscError(f'{name} must be {self.arm.dof} finite values, got {list(value)}')
        return array

    # --- joint states, waiting ------------------------------------------------------------

    async def _wait_states(self, updates: float) -> None:
        error = await self.recorder.wait(updates)
        if self._abort:
            raise Aborted('aborted')
        if error:
            raise StageError(error)

    def _on_watchdog_timer(self) -> None:
        self.client.cancel_overdue()
        timeout = self.get_parameter('state_timeout').value
        if self.recorder.count == self._stage_count:
            # No state yet in this stage: the nodes may still be discovering each other.
            timeout = max(timeout, DISCOVERY_TIMEOUT)
        if self.recorder.waiting and time.monotonic() - self.recorder.last_state_wall > timeout:
            self.recorder.resolve(f'no joint states for {timeout} s: is the arm (sim_node) '
                                  'and the controller running?')

    # --- talking to the controller and the simulator --------------------------------------

    async def _set_controller(self, attempts: int = 2, **values) -> None:
        await self.client.set_controller(attempts=attempts, **values)

    async def _release_to(self, mode: str, **values) -> None:
        # The controller's next `configured` event of this mode says from which stamp on the
        # states are the experiment's.
        self.recorder.expect_release(mode)
        await self._set_controller(mode=mode, **values)

    async def _place(self, gravity, inertia, kp, start: Optional[np.ndarray] = None,
                     **extra) -> None:
        # Hold the arm at the release with this experiment's model; the hold's steady
        # error (the model error over the hold gain) is what the reset then removes.
        start = self.displacement if start is None else start
        await self._set_controller(mode='hold', q0=start, gravity_factors=gravity,
                                   inertia_factors=inertia, kp=kp, free_joints=[],
                                   fall_limit=self.get_parameter('fall_limit').value, **extra)
        await self._wait_states(self.get_parameter('settle_updates').value)
        await self.client.set_initial_positions(start)
        if await self.client.reset_arm():
            await self._wait_states(2)

    async def _experiment(self, stage: str, factor: float, updates: int, label: str) -> dict:
        """Run one experiment with a common factor; log it; return its record."""
        n = self.arm.dof
        kp = self.get_parameter('kp').value
        if stage == 'gravity':
            gravity, inertia, mode = np.full(n, factor), self.inertia_factors, 'gravity'
        else:
            gravity, inertia, mode = self.gravity_factors, np.full(n, factor), 'proportional'
        wall = time.monotonic()
        await self._place(gravity, inertia, kp, estimates_file='')
        await self._release_to(mode=mode, q0=self.center)
        t, q, dq = await self._record(updates, label, np.ones(n, dtype=bool))
        tolerance = self.get_parameter('still_tolerance').value
        joints = [analyse(t, q[:, j], self.center[j], self.get_parameter('fall_limit').value,
                          tolerance, fell=self.recorder.fell) for j in range(n)]
        first = joints[0]
        record = {
            'experiment': self.experiments_done + 1, 'stage': stage, 'label': label,
            'mode': mode, 'factor': factor, 'gravity_factors': gravity,
            'inertia_factors': inertia, 'kp': kp if mode == 'proportional' else None,
            'updates': int(round((t[-1] - t[0]) / self.arm.time_step)),
            'updates_asked': updates, 'samples': len(t), 'fell': self.recorder.fell,
            'omega': first.omega, 'omega_std': first.omega_std, 'damping': first.damping,
            'period': first.period, 'periods': first.periods,
            'periods_crude': first.periods_crude, 'still': first.still,
            'reason': first.reason, 'simulated_seconds': float(t[-1] - t[0]),
            'wall_seconds': time.monotonic() - wall,
            'joints': {name: o.to_dict() for name, o in zip(self.arm.joint_names, joints)}}
        self.experiments_done += 1
        self._save_trace(t, q, dq)
        append_jsonl(self._run_dir / 'experiments.jsonl', record)
        self.experiment_publisher.publish(String(data=to_json(record)))
        omega = 'fell' if self.recorder.fell else (
            'still' if first.still else f'omega {first.omega:.4f} rad/s, '
            f'{first.periods:.2f} periods ({first.periods_crude:.1f} counted)'
            if first.enough else first.reason)
        self.get_logger().info(f'{stage} experiment {self.experiments_done} ({label}): '
                               f'factor {factor:.4f}: {omega}')
        return record

    def _save_trace(self, t: np.ndarray, q: np.ndarray, dq: np.ndarray) -> None:
        folder = self._run_dir / 'traces'
        folder.mkdir(exist_ok=True)
        write_trace(folder / f'experiment_{self.experiments_done:03d}.csv', t, q, dq,
                    self.arm.joint_names)

    async def _record(self, updates: int, label: str, watched: np.ndarray):
        """Record ``updates`` time steps of a released experiment (see _record_seconds)."""
        return await self._record_seconds(updates * self.arm.time_step, label, watched)

    async def _record_seconds(self, seconds: float, label: str, watched: np.ndarray,
                              fall_center: Optional[np.ndarray] = None):
        """Record the joint states of a released experiment: (t [s], q [rad], dq [rad/s])."""
        # Recording starts when the controller has confirmed the release, so that no state
        # of the hold is taken for part of the oscillation (the answer can take a while), and
        # lasts `seconds` of the arm's time (its stamps), however many messages that is.
        self.recorder.start(seconds, watched, self.center if fall_center is None else fall_center,
                            self.get_parameter('fall_limit').value)
        try:
            await self._wait_states(math.inf)
        finally:
            trace = self.recorder.stop()
        if len(trace) < 10:
            raise StageError(f'only {len(trace)} joint states recorded')
        t = np.array([sample[0] for sample in trace])
        q = np.array([sample[1] for sample in trace])
        dq = np.array([sample[2] for sample in trace])
        self._last_trace = (t, q, label)
        return t, q, dq

    async def _model_experiment(self, experiment: Experiment) -> dict:
        """Run one experiment the model strategy planned; log it; hand it back."""
        wall = time.monotonic()
        mask = experiment.free_mask()
        free = [name for name, on in zip(self.arm.joint_names, mask) if on]
        await self._place(experiment.gravity_factors, experiment.inertia_factors,
                          experiment.kp, start=experiment.start, estimates_file='',
                          hold_kp=experiment.hold_kp, hold_kv=experiment.hold_kv)
        await self._release_to(mode=experiment.mode, q0=experiment.center,
                               free_joints=free)
        watched = mask
        t, q, dq = await self._record(experiment.updates, experiment.label, watched)
        # Solving a joint simulates its experiments for a second or more: in a thread, so
        # that the executor goes on serving the other callbacks.
        observation = await self._in_thread(self._strategy.tell, experiment, t, q, dq,
                                            self.recorder.fell)
        o = observation.oscillation
        record = {
            'experiment': self.experiments_done + 1, 'stage': experiment.stage,
            'strategy': 'model', 'label': experiment.label, 'mode': experiment.mode,
            'free_joints': free, 'factor': float(experiment.gravity_factors[
                experiment.joint]) if experiment.stage == 'gravity' else None,
            'gravity_factors': experiment.gravity_factors,
            'inertia_factors': experiment.inertia_factors,
            'kp': experiment.kp if experiment.mode == 'proportional' else None,
            'hold_kp': experiment.hold_kp, 'hold_kv': experiment.hold_kv,
            'start': experiment.start,
            'updates': int(round((t[-1] - t[0]) / self.arm.time_step)),
            'updates_asked': experiment.updates, 'samples': len(t), 'fell': self.recorder.fell,
            'omega': o.omega, 'omega_std': o.omega_std, 'damping': o.damping,
            'period': o.period, 'periods': o.periods, 'periods_crude': o.periods_crude,
            'still': o.still, 'reason': o.reason,
            'simulated_seconds': float(t[-1] - t[0]),
            'wall_seconds': time.monotonic() - wall,
            'estimate': self._strategy.base_values()}
        self.experiments_done += 1
        self._save_trace(t, q, dq)
        append_jsonl(self._run_dir / 'experiments.jsonl', record)
        self.experiment_publisher.publish(String(data=to_json(record)))
        self.get_logger().info(
            f'{experiment.stage} experiment {self.experiments_done} ({experiment.label}): '
            + ('fell' if self.recorder.fell
               else f'omega {o.omega:.5f} rad/s, {o.periods:.2f} periods'))
        if self.recorder.fell:
            # The fall guard holds the arm where it caught it; the strategy plans again.
            await self._set_controller(mode='hold', q0=self.center)
        return record

    async def _in_process(self, function, *args):
        """Run a long computation in the worker process; await it without blocking."""
        # A thread would share the interpreter lock with this node's callbacks: beside a
        # 1 kHz state loop a 20 s fit took minutes. A process has a core of its own.
        if self._worker is None:
            self._worker = ProcessPoolExecutor(
                max_workers=1, mp_context=multiprocessing.get_context('spawn'),
                initializer=_ignore_interrupts)
        future = Future()
        job = self._worker.submit(function, *args)

        def done(job):
            try:
                future.set_result((True, job.result()))
            except Exception as err:  # noqa: B902 (handed to the awaiting coroutine)
                future.set_result((False, err))

        job.add_done_callback(done)
        ok, value = await future
        if not ok:
            raise value
        return value

    async def _in_thread(self, function, *args):
        """Run a long computation in a thread and await its result without blocking."""
        future = Future()

        def work():
            try:
                future.set_result((True, function(*args)))
            except Exception as err:  # noqa: B902 (handed to the awaiting coroutine)
                future.set_result((False, err))

        threading.Thread(target=work, daemon=True).start()
        ok, value = await future
        if not ok:
            raise value
        return value

    async def _poses_stage(self) -> str:
        settings = identifier_parameters.pose_settings(self)
        strategy = PoseStrategy(self.arm, settings)
        try:
            # Planning replays every candidate on the prior: seconds on a 7-joint arm.
            plan = await self._in_process(plan_for, self.arm, settings)
            strategy.adopt(plan)
        except NatoscError as err:
            raise StageError(f'no experiment plan: {err}') from None
        self.get_logger().info(
            f'poses: {len(plan.experiments)} experiments planned, information rank '
            f'{plan.rank} of {strategy.loop.unknowns}, condition number {plan.condition:.3g}')
        while (experiment := strategy.propose()) is not None:
            record = await self._pose_experiment(experiment)
            try:
                strategy.tell(record)
            except NatoscError as err:
                raise StageError(str(err)) from None
        try:
            identification = await self._in_process(identify_records, self.arm, settings,
                                                    plan, strategy.records)
        except NatoscError as err:
            raise StageError(str(err)) from None
        self._identification = identification
        self.get_logger().info('poses: identified\n' + summary_table(identification))
        fit = identification.fit
        nb = len(identification.base.names)
        return (f'poses: {int(fit.determined[:nb].sum())} of {nb} base parameters determined,'
                f' fit {fit.rms:.2g} rad rms ({len(identification.records)} experiments, '
                f'{identification.simulated_seconds:.1f} s simulated)')

    async def _pose_experiment(self, experiment: PoseExperiment) -> Record:
        """Place, release and record one pose experiment; log it; give its record."""
        wall = time.monotonic()
        ones = np.ones(self.arm.dof)
        await self._place(ones, ones, experiment.kp, start=experiment.start,
                          estimates_file='')
        await self._release_to(mode=experiment.mode, q0=experiment.q0, kp=experiment.kp,
                               free_joints=[])
        t, q, dq = await self._record_seconds(experiment.duration, experiment.label,
                                              np.ones(self.arm.dof, dtype=bool), experiment.q0)
        fell = self.recorder.fell
        record = Record(experiment, t - t[0], q, dq, fell=fell)
        self.experiments_done += 1
        self._save_trace(t, q, dq)
        entry = {'experiment': self.experiments_done, 'stage': 'poses', 'strategy': 'poses',
                 **experiment.to_dict(), 'samples': len(t), 'fell': fell,
                 'simulated_seconds': float(t[-1] - t[0]),
                 'mean_offset': (np.mean(q, axis=0) - experiment.q0).tolist(),
                 'wall_seconds': time.monotonic() - wall}
        append_jsonl(self._run_dir / 'experiments.jsonl', entry)
        self.experiment_publisher.publish(String(data=to_json(entry)))
        outcome = 'fell' if fell else f'{float(t[-1] - t[0]):.2f} s recorded'
        self.get_logger().info(f'poses experiment {self.experiments_done} ({experiment.label}, '
                               f'kp {experiment.kp:.3g} 1/s^2): {outcome}')
        if fell:
            await self._set_controller(mode='hold', q0=q[-1])
        return record

    async def _model_stage(self, stage: str) -> str:
        if self._strategy is None:
            self._strategy = ModelIdentification(self.arm, self.displacement, self.center,
                                                 identifier_parameters.model_settings(self))
            self.get_logger().info(f'model strategy on {self.arm.dof} joints')
        records = []
        try:
            while (experiment := self._strategy.propose(stage)) is not None:
                records.append(await self._model_experiment(experiment))
            summary = await self._in_thread(self._strategy.finish, stage)
        except StrategyError as err:
            raise StageError(str(err)) from None
        self._plots(stage, records)
        if stage == 'gravity':
            self.gravity_factors = self._strategy.gravity_factors()
        return summary

    # --- stages ---------------------------------------------------------------------------

    async def _gravity_stage(self) -> str:
        p = self.get_parameter
        if p('strategy').value == 'model':
            return await self._model_stage('gravity')
        search = PaperGravitySearch(start=p('gravity_start').value,
                                    coarse=p('gravity_coarse_step').value,
                                    fine=p('gravity_fine_step').value)
        records = []
        while (factor := search.propose()) is not None:
            record = await self._experiment('gravity', factor, p('gravity_updates').value,
                                            f'gravity {len(records) + 1}')
            records.append(record)
            search.tell(Trial(factor, record['fell'], _finite(record['omega'])))
        best, fell_at = search.result()
        self._plots('gravity', records)
        if best is None:
            raise StageError(f'the arm fell at every factor down from {search.start}')
        self.gravity_factors = np.full(self.arm.dof, best)
        bracket = f'fell at {fell_at:.4f}' if fell_at is not None else 'no fall seen'
        return f'gravity factor {best:.4f} ({bracket}; {len(records)} experiments)'

    async def _inertia_stage(self) -> str:
        p = self.get_parameter
        if p('strategy').value == 'model':
            return await self._model_stage('inertia')
        search = PaperInertiaSearch(kp=p('kp').value, start=p('inertia_start').value,
                                    step=p('inertia_step').value)
        records = []
        while (factor := search.propose()) is not None:
            record = await self._experiment('inertia', factor, p('inertia_updates').value,
                                            f'inertia {len(records) + 1}')
            records.append(record)
            search.tell(Trial(factor, record['fell'], _finite(record['omega'])))
        best = search.result()
        self._plots('inertia', records)
        if best is None:
            raise StageError(search.reason or 'omega^2 = kp was not bracketed '
                             '(see experiments.jsonl)')
        self.inertia_factors = np.full(self.arm.dof, best)
        return f'inertia factor {best:.4f} ({len(records)} experiments)'

    async def _run(self, name: str, stages, response: Trigger.Response) -> Trigger.Response:
        if self.stage is not None:
            response.success = False
            response.message = (f'busy: {self.stage} is running ({self.experiments_done} '
                                'experiments done); call ~/abort to stop it')
            return response
        self.stage, self._abort, self.experiments_done = name, False, 0
        self._identification = None
        if self.get_parameter('strategy').value == 'poses' and name != 'sweep':
            # One run identifies every base parameter: gravity and inertia are not stages.
            stages = [self._poses_stage]
        if name != 'identify_inertia':
            # A new gravity stage starts from the prior; the inertia stage alone builds on
            # the gravity stage of the last run.
            self._strategy = None
        self._stage_count = self.recorder.count
        self.recorder.last_state_wall = time.monotonic()
        summary = []
        try:
            self._run_dir = new_run_directory(self.get_parameter('results_dir').value, name)
            if stages[0] != self._poses_stage:
                # The pose strategy places every release itself (from the joint limits).
                await self.client.set_initial_positions(self.displacement)
            for stage in stages:
                summary.append(await stage())
            path = self._write_identified(summary, stages)
            if (self._strategy is not None or self._identification is not None) and \
                    name != 'sweep':
                # The controller now runs on the identified link parameters.
                await self._set_controller(mode='hold', q0=self.center,
                                           estimates_file=str(path),
                                           gravity_factors=np.ones(self.arm.dof),
                                           inertia_factors=np.ones(self.arm.dof),
                                           free_joints=[])
            else:
                await self._set_controller(mode='hold', q0=self.center,
                                           gravity_factors=self.gravity_factors,
                                           inertia_factors=self.inertia_factors)
            response.success = True
            response.message = f'{"; ".join(summary)}; results in {self._run_dir}'
        except Exception as err:  # noqa: B902 (a failed run must not take the node down)
            kept = f'{self.experiments_done} experiments kept in {self._run_dir}'
            if not isinstance(err, (StageError, NatoscError)):
                # A bug or a numerical failure: say where, keep serving.
                self.get_logger().error(f'{name}: unexpected error\n{traceback.format_exc()}')
                err = StageError(f'{type(err).__name__}: {err}')
            if isinstance(err, Aborted):
                self.get_logger().warning(f'{name} aborted: {kept}')
                response.message = f'aborted after {self.experiments_done} experiments; {kept}'
            else:
                self.get_logger().error(f'{name} failed: {err}')
                response.message = f'failed: {err}; {kept}'
            response.success = False
            await self._hold_where_it_is()
        finally:
            self.stage = None
        return response

    async def _hold_where_it_is(self) -> None:
        self._abort = False
        if not self.client.controller.service_is_ready():
            self.get_logger().error('the controller is gone: the arm is not held')
            return
        try:
            await self._set_controller(attempts=1, mode='hold', q0=self._last_position())
        except (StageError, NatoscError) as err:
            self.get_logger().error(f'could not hold the arm: {err}')

    def _last_position(self) -> np.ndarray:
        if self._last_trace is not None and len(self._last_trace[1]):
            return self._last_trace[1][-1]
        return self.center

    def _write_identified(self, summary: List[str], stages) -> Path:
        folder, arm = self._run_dir, self.arm
        if self._identification is not None:
            return write_pose_results(folder, arm, self._identification, summary)
        if self._strategy is None or self.stage == 'sweep':
            return write_paper_results(folder, arm, Factors(self.gravity_factors,
                                                            self.inertia_factors), summary)
        return write_model_results(folder, arm, self._strategy, summary)

    def _plots(self, stage: str, records: List[dict]) -> None:
        if not self.get_parameter('plots').value or not records:
            return
        try:
            plot_sweep(self._run_dir / f'{stage}_periods.png', records,
                       f'{self.arm.name}: {stage} stage')
            if self._last_trace is not None:
                t, q, label = self._last_trace
                plot_trace(self._run_dir / f'{stage}_last_trace.png', t, q,
                           self.arm.joint_names, f'{self.arm.name}: {label}')
        except (OSError, ValueError) as err:
            self.get_logger().warning(f'no plots: {err}')

    async def _sweep_stage(self) -> str:
        p = self.get_parameter
        stage = p('sweep_stage').value
        factors = identifier_parameters.array(self, 'sweep_factors')
        updates = p(f'{stage}_updates').value
        records = []
        for k, factor in enumerate(factors):
            records.append(await self._experiment(stage, float(factor), updates,
                                                  f'sweep {k + 1} of {len(factors)}'))
        self._plots(f'sweep_{stage}', records)
        return f'sweep of {len(records)} {stage} factors'

    # --- services -------------------------------------------------------------------------

    async def _on_identify_gravity(self, request, response):
        return await self._run('identify_gravity', [self._gravity_stage], response)

    async def _on_identify_inertia(self, request, response):
        return await self._run('identify_inertia', [self._inertia_stage], response)

    async def _on_identify(self, request, response):
        return await self._run('identify', [self._gravity_stage, self._inertia_stage],
                               response)

    async def _on_sweep(self, request, response):
        p = self.get_parameter
        factors = identifier_parameters.array(self, 'sweep_factors')
        problem = None
        if p('sweep_stage').value not in STAGES:
            problem = f'sweep_stage must be one of {STAGES}, got {p("sweep_stage").value!r}'
        elif not factors:
            problem = 'sweep_factors is empty: set it to the factors to run'
        elif not all(math.isfinite(f) and 0.0 < f < 10.0 for f in factors):
            problem = f'sweep_factors must be finite and in (0, 10), got {factors}'
        if problem:
            response.success, response.message = False, problem
            return response
        return await self._run('sweep', [self._sweep_stage], response)

    def _on_abort(self, request, response):
        if self.stage is None:
            response.success, response.message = False, 'nothing is running'
            return response
        self._abort = True
        self.recorder.resolve(None)
        response.success = True
        response.message = f'aborting {self.stage} after {self.experiments_done} experiments'
        return response


def _ignore_interrupts() -> None:
    # Ctrl-C (or a SIGINT to the process group) stops the node; the node stops its worker.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _finite(value) -> float:
    return math.nan if value is None else float(value)


def main(args=None) -> int:
    """
    Run the identifier until interrupted.

    :param args: Command line arguments for rclpy.
    :return: Process exit code: 0, or 1 if the arm or a parameter is invalid.
    """
    return run_node(IdentifierNode, 'identifier', args)
