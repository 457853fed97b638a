"""
The identifier node: runs the paper's experiments through the controller, measures, decides.

Each experiment places the arm at the initial displacement with the controller's ``hold``
mode (as on a real arm; on the simulator ``/sim/reset`` then puts it there exactly, at rest),
switches the controller to the experiment's mode and factors, records the joint states for a
number of updates, and measures the oscillation. Services start a stage; a stage never
blocks the executor: every wait is an ``await`` in a coroutine callback.
"""

from concurrent.futures import ProcessPoolExecutor
import json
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
from rcl_interfaces.srv import SetParameters, SetParametersAtomically
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from .conversions import JointStateReader
from .core import default_initial_positions, find_config, load_arm, NatoscError
from .core.base import link_scales, nearest_parameters, planar_link_values
from .core.identification.experiments import PoseExperiment, Record
from .core.identification.fit import FitSettings
from .core.identification.planning import PlanSettings
from .core.identification.report import report_dict, summary_table
from .core.identification.strategy import (Identification, identify_records, plan_for,
                                           PoseSettings, PoseStrategy)
from .core.identification.urdf_export import identified_urdf
from .core.model import Factors
from .core.model_strategy import (Experiment, ModelIdentification, ModelSettings,
                                  StrategyError)
from .core.results import (append_jsonl, identified_parameters, links_of, new_run_directory,
                           plot_sweep, plot_trace, to_json, write_atomic, write_identified,
                           write_trace)
from .core.strategy import PaperGravitySearch, PaperInertiaSearch, Trial
from .node_tools import describe, run_node

STAGES = ('gravity', 'inertia')
#: How long a release may go unconfirmed by the controller's ``configured`` event [s].
RELEASE_TIMEOUT = 2.0
STRATEGIES = ('model', 'paper', 'poses')

#: How long a stage waits for a service of the controller or the simulator to appear [s].
DISCOVERY_TIMEOUT = 30.0


class StageError(NatoscError):
    """A stage cannot go on (a refused parameter, a dead arm, an abort)."""


class Aborted(StageError):
    """The user called ~/abort."""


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
        self._declare()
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
        self._reader = JointStateReader(self.arm.joint_names)
        self._count = 0
        self._stage_count = 0
        self._last_state_wall = time.monotonic()
        self._waiters: List[tuple] = []
        self._deadlines: List[tuple] = []
        self._recording: Optional[list] = None
        self._watched = np.ones(n, dtype=bool)
        self._record_span = 0.0
        self._fell = False
        self._last_trace = None
        self._strategy: Optional[ModelIdentification] = None
        self._identification: Optional[Identification] = None
        self._worker: Optional[ProcessPoolExecutor] = None
        self._fall_center = self.center
        self._sim_start: Optional[list] = None
        self._configured: List[tuple] = []
        self._release: Optional[tuple] = None
        self._release_after: Optional[float] = None
        if self.get_parameter('strategy').value not in STRATEGIES:
            raise NatoscError(f'strategy must be one of {STRATEGIES}, got '
                              f'{self.get_parameter("strategy").value!r}')
        self._model_settings().validated()
        self._pose_settings().plan.validated()

        group = self._group = ReentrantCallbackGroup()
        controller = p('controller').value
        sim = p('sim_node').value
        self.controller_client = self.create_client(
            SetParametersAtomically, f'/{controller}/set_parameters_atomically',
            callback_group=group)
        self.sim_parameters_client = (self.create_client(
            SetParameters, f'/{sim}/set_parameters', callback_group=group) if sim else None)
        self.reset_client = (self.create_client(Trigger, f'/{sim}/reset', callback_group=group)
                             if sim else None)
        self.experiment_publisher = self.create_publisher(String, '~/experiments', 100)
        self.event_subscription = self.create_subscription(
            String, f'/{controller}/events', self._on_controller_event,
            QoSProfile(depth=20, durability=DurabilityPolicy.TRANSIENT_LOCAL),
            callback_group=group)
        self.state_subscription = self.create_subscription(
            JointState, '/joint_states', self._on_joint_state, 1000, callback_group=group)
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
        self.get_logger().info(f'arm {self.arm.name!r}, controller /{controller}, '
                               f'placement: hold{" + /" + sim + "/reset" if sim else ""}')

    def _declare(self) -> None:
        d = self.declare_parameter
        d('arm', 'arm_2dof.yaml', describe("Arm description (as the controller's)"))
        d('strategy', 'model', describe(
            'model: planar arms, gravity and inertia stages fitted per link (default); '
            'poses: any serial arm (URDF), oscillations about planned poses, every base '
            'parameter fitted; paper: the common-factor search of section III-C'))
        d('poses_experiments', 8, describe('poses: experiments in the plan', False))
        d('poses_duration', 3.0, describe('poses: length of each record [s]', False, 0.1,
                                          600.0))
        d('poses_omega', 2.0 * math.pi, describe(
            'poses: natural frequency of the law, kp = omega^2 (raised where gravity needs) '
            '[rad/s]', False, 0.1, 100.0))
        d('poses_amplitude', 0.05, describe(
            'poses: release displacement of the lightest joint [rad]', False, 1e-3, 0.5))
        d('poses_margin', 0.15, describe(
            "poses: share of each joint's range kept free at both ends [-]", False, 0.0,
            0.45))
        d('poses_prior_uncertainty', 0.3, describe(
            "poses: relative error the prior's parameters may have [-]", False, 0.01, 0.95))
        d('poses_seed', 0, describe('poses: seed of the candidate poses', False))
        d('model_gravity_omega', [4.0, 5.7], describe(
            'model: target omega of the two gravity experiments [rad/s]'))
        d('model_inertia_omega', [4.0, 5.7], describe(
            'model: target omega of the two inertia experiments [rad/s]'))
        d('model_layout', 'all_free', describe(
            'model: all_free (every joint free in each experiment, whole records fitted; 2 '
            'experiments per stage) or one_free (one joint free at a time, the others held, '
            'omegas fitted; 2 per joint and stage)'))
        d('model_periods', 1.5, describe('model: periods recorded per experiment', False,
                                         0.6, 100.0))
        d('model_prior_uncertainty', 0.25, describe(
            "model: largest relative error of the prior's first moments (the first gravity "
            'factor stays above it, so the arm never falls) [-]', False, 0.0, 0.95))
        d('model_hold_kp', 100.0, describe('model: gain of the held joints [1/s^2]', False,
                                           1.0, 1e5))
        d('model_hold_kv', 8.0, describe('model: damping of the held joints [1/s]', False,
                                         0.0, 1e3))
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
        d('settle_updates', 300, describe('Updates the hold gets to place the arm', False))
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

    def _array(self, name: str) -> list:
        # Arrays are declared typed without a default (an empty list would type as bytes).
        return list(self.get_parameter_or(name, Parameter(name, value=None)).value or [])

    def _vector(self, name: str, default: np.ndarray) -> np.ndarray:
        value = self._array(name)
        if not value:
            return np.array(default, dtype=float)
        array = np.array(value, dtype=float)
        if array.shape != (self.arm.dof,) or not np.all(np.isfinite(array)):
            raise NatoscError(f'{name} must be {self.arm.dof} finite values, got {list(value)}')
        return array

    # --- joint states, waiting ------------------------------------------------------------

    def _on_joint_state(self, msg: JointState) -> None:
        try:
            stamp, q, dq, _ = self._reader.read(msg)
        except NatoscError as err:
            self.get_logger().error(f'ignoring joint state: {err}', throttle_duration_sec=1.0)
            return
        self._count += 1
        self._last_state_wall = time.monotonic()
        if self._recording is not None:
            after = self._released_after()
            if after is not None and stamp > after and (
                    not self._recording or stamp > self._recording[-1][0]):
                # By stamp: a re-sent state is not a new sample, and a state the controller
                # answered before the release belongs to the hold.
                self._recording.append((stamp, q, dq))
            if not self._recording:
                self._resolve_waiters(None, due_only=True)
                return
            limit = self.get_parameter('fall_limit').value
            span = self._recording[-1][0] - self._recording[0][0]
            if np.any(np.abs(q - self._fall_center)[self._watched] > limit):
                self._fell = True
                self._resolve_waiters(None)
                return
            if span >= self._record_span - 1e-9:
                self._resolve_waiters(None)
                return
        self._resolve_waiters(None, due_only=True)

    def _on_controller_event(self, msg: String) -> None:
        try:
            event = json.loads(msg.data)
        except ValueError:
            return
        if isinstance(event, dict) and event.get('event') == 'configured':
            self._configured.append((event.get('stamp'), event.get('mode')))
            # Only the events since the last release matter; a user's changes between
            # experiments must not pile up.
            del self._configured[:-100]

    def _released_after(self) -> Optional[float]:
        """Give the stamp after which the states are the experiment's; None: not known yet."""
        if self._release is None:
            return -math.inf
        if self._release_after is None:
            mode, sent = self._release
            for stamp, event_mode in self._configured:
                if event_mode == mode:
                    self._release_after = -math.inf if stamp is None else float(stamp)
                    break
            else:
                if time.monotonic() - sent > RELEASE_TIMEOUT:
                    # A controller without the event: the first samples may be the hold's.
                    self.get_logger().warning(
                        'the controller did not say when the release took effect; '
                        'recording from now', throttle_duration_sec=10.0)
                    self._release_after = -math.inf
        return self._release_after

    def _resolve_waiters(self, error, due_only: bool = False) -> None:
        keep = []
        for target, future in self._waiters:
            if due_only and self._count < target:
                keep.append((target, future))
            elif not future.done():
                future.set_result(error)
        self._waiters = keep

    async def _wait_states(self, updates: int) -> None:
        future = Future()
        self._waiters.append((self._count + updates, future))
        error = await future
        if self._abort:
            raise Aborted('aborted')
        if error:
            raise StageError(error)

    async def _sleep(self, seconds: float) -> None:
        """Wait without blocking the executor (a one-shot timer resolves a future)."""
        future = Future()

        def wake():
            timer.cancel()
            future.set_result(None)

        timer = self.create_timer(seconds, wake, callback_group=self._group)
        await future
        self.destroy_timer(timer)

    async def _call(self, client, request, what: str, timeout: float = 5.0,
                    attempts: int = 2):
        """Call a service without blocking; fail the stage if it does not answer in time."""
        deadline = time.monotonic() + DISCOVERY_TIMEOUT
        while not client.service_is_ready():
            # Nodes started together discover each other within a second or so, several on a
            # loaded machine.
            if time.monotonic() > deadline or self._abort:
                raise StageError(f'{what} ({client.srv_name}) is not there')
            await self._sleep(0.1)
        for _ in range(attempts):
            # A request sent while a restarted server is still being matched (a killed one
            # stays discoverable for a while) is lost: ask again.
            future = client.call_async(request)
            self._deadlines.append((time.monotonic() + timeout, future))
            response = await future
            if not future.cancelled() and response is not None:
                return response
            if self._abort:
                break
        raise StageError(f'{what} ({client.srv_name}) did not answer in {attempts} x '
                         f'{timeout} s')

    def _on_watchdog_timer(self) -> None:
        now = time.monotonic()
        for deadline, future in self._deadlines:
            if now > deadline and not future.done():
                future.cancel()
        self._deadlines = [(d, f) for d, f in self._deadlines if not f.done()]
        timeout = self.get_parameter('state_timeout').value
        if self._count == self._stage_count:
            # No state yet in this stage: the nodes may still be discovering each other.
            timeout = max(timeout, DISCOVERY_TIMEOUT)
        if self._waiters and time.monotonic() - self._last_state_wall > timeout:
            self._resolve_waiters(f'no joint states for {timeout} s: is the arm (sim_node) '
                                  'and the controller running?')

    # --- talking to the controller and the simulator --------------------------------------

    async def _set_controller(self, attempts: int = 2, **values) -> None:
        request = SetParametersAtomically.Request(parameters=[
            _parameter(name, value).to_parameter_msg() for name, value in values.items()])
        response = await self._call(self.controller_client, request, 'the controller',
                                    attempts=attempts)
        if not response.result.successful:
            raise StageError(f'the controller refused {sorted(values)}: '
                             f'{response.result.reason}')

    async def _release_to(self, mode: str, **values) -> None:
        # The controller's next `configured` event of this mode says from which stamp on the
        # states are the experiment's.
        self._configured.clear()
        self._release = (mode, time.monotonic())
        self._release_after = None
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
        if self.sim_parameters_client is not None and \
                self.sim_parameters_client.service_is_ready() and \
                self._sim_start != list(start):
            request = SetParameters.Request(parameters=[Parameter(
                'initial_positions', value=[float(v) for v in start]).to_parameter_msg()])
            await self._call(self.sim_parameters_client, request, 'the simulator')
            self._sim_start = list(start)
        if self.reset_client is not None and self.reset_client.service_is_ready():
            response = await self._call(self.reset_client, Trigger.Request(), 'the reset')
            if not response.success:
                raise StageError(f'{self.reset_client.srv_name} failed: {response.message}')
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
                          tolerance, fell=self._fell) for j in range(n)]
        first = joints[0]
        record = {
            'experiment': self.experiments_done + 1, 'stage': stage, 'label': label,
            'mode': mode, 'factor': factor, 'gravity_factors': gravity,
            'inertia_factors': inertia, 'kp': kp if mode == 'proportional' else None,
            'updates': int(round((t[-1] - t[0]) / self.arm.time_step)),
            'updates_asked': updates, 'samples': len(t), 'fell': self._fell,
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
        omega = 'fell' if self._fell else (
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

    async def _record_seconds(self, seconds: float, label: str, watched: np.ndarray):
        """Record the joint states of a released experiment: (t [s], q [rad], dq [rad/s])."""
        # Recording starts when the controller has confirmed the release, so that no state
        # of the hold is taken for part of the oscillation (the answer can take a while), and
        # lasts `seconds` of the arm's time (its stamps), however many messages that is.
        self._recording, self._fell, self._watched = [], False, watched
        self._record_span = seconds
        try:
            await self._wait_states(math.inf)
        finally:
            trace, self._recording = self._recording, None
            self._release = self._release_after = None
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
                                            self._fell)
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
            'updates_asked': experiment.updates, 'samples': len(t), 'fell': self._fell,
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
            + ('fell' if self._fell else f'omega {o.omega:.5f} rad/s, {o.periods:.2f} periods'))
        if self._fell:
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

    def _model_settings(self) -> ModelSettings:
        p = self.get_parameter
        return ModelSettings(
            gravity_omega=tuple(self._array('model_gravity_omega')),
            inertia_omega=tuple(self._array('model_inertia_omega')),
            periods=p('model_periods').value, layout=p('model_layout').value,
            prior_uncertainty=p('model_prior_uncertainty').value,
            hold_kp=p('model_hold_kp').value, hold_kv=p('model_hold_kv').value,
            still_tolerance=p('still_tolerance').value)

    def _pose_settings(self) -> PoseSettings:
        p = self.get_parameter
        plan = PlanSettings(
            experiments=p('poses_experiments').value, duration=p('poses_duration').value,
            omega=p('poses_omega').value, amplitude=p('poses_amplitude').value,
            margin=p('poses_margin').value,
            prior_uncertainty=p('poses_prior_uncertainty').value, seed=p('poses_seed').value,
            fall_limit=p('fall_limit').value)
        return PoseSettings(plan=plan, fit=FitSettings(
            prior_uncertainty=p('poses_prior_uncertainty').value))

    async def _poses_stage(self) -> str:
        settings = self._pose_settings()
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
        self._fall_center = experiment.q0
        try:
            await self._release_to(mode=experiment.mode, q0=experiment.q0, kp=experiment.kp,
                                   free_joints=[])
            t, q, dq = await self._record_seconds(experiment.duration, experiment.label,
                                                  np.ones(self.arm.dof, dtype=bool))
        finally:
            self._fall_center = self.center
        fell = self._fell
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
                                                 self._model_settings())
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
        self._stage_count, self._last_state_wall = self._count, time.monotonic()
        summary = []
        try:
            self._run_dir = new_run_directory(self.get_parameter('results_dir').value, name)
            if self.sim_parameters_client is not None and stages[0] != self._poses_stage and \
                    self.sim_parameters_client.service_is_ready():
                # The pose strategy places every release itself (from the joint limits).
                request = SetParameters.Request(parameters=[Parameter(
                    'initial_positions', value=self.displacement.tolist()).to_parameter_msg()])
                await self._call(self.sim_parameters_client, request, 'the simulator')
                self._sim_start = self.displacement.tolist()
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
        if not self.controller_client.service_is_ready():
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
        path = self._run_dir / 'identified.yaml'
        strategy = self._strategy
        if self._identification is not None:
            identification = self._identification
            parameters = {'arm': self.arm.name, 'strategy': 'poses',
                          **report_dict(self.arm, identification),
                          'links': links_of(self.arm, identification.theta)}
            write_identified(path, parameters, header=(
                f'natosc_ros identifier, arm {self.arm.name}, strategy poses\n'
                + '\n'.join(summary) + '\nController: -p estimates_file:=<this file>; '
                'identified.urdf beside it has the same inertials'))
            write_atomic(self._run_dir / 'identified.urdf',
                         identified_urdf(self.arm, identification.theta))
            return path
        if strategy is None or self.stage == 'sweep':
            parameters = identified_parameters(
                self.arm, Factors(self.gravity_factors, self.inertia_factors))
            name = 'paper'
        else:
            name = 'model'
            base = strategy.base
            values = strategy.base.of(strategy.theta)
            # The controller gets the full link set nearest to the prior that has these base
            # parameters; the report says which ones the experiments fixed.
            theta = nearest_parameters(base, values, strategy.prior,
                                       link_scales(strategy.controller.model))
            solved = sorted((n for n in set().union(*strategy.solved.values())
                             if n in base.names), key=base.names.index)
            parameters = {
                'arm': self.arm.name, 'strategy': 'model',
                'base_parameters': base.as_dict(values),
                'identified': solved,
                'from_prior': [n for n in base.names if n not in solved],
                'viscous_friction': {self.arm.joint_names[k]: float(b)
                                     for k, b in enumerate(strategy.friction)},
                'factors': {'gravity': strategy.gravity_factors().tolist(),
                            'inertia': [1.0] * self.arm.dof},
                'links': links_of(self.arm, theta),
                'if_uniform_bars': {
                    'assumption': 'known link lengths, uniform slender bars (centre of mass '
                                  'in the middle): the masses follow from MZR',
                    'links': planar_link_values(self.arm, base.as_dict(values))}}
        write_identified(path, parameters, header=(
            f'natosc_ros identifier, arm {self.arm.name}, strategy {name}\n'
            + '\n'.join(summary) + '\nController: -p estimates_file:=<this file>'))
        return path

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
        factors = self._array('sweep_factors')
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
        factors = self._array('sweep_factors')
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
        self._resolve_waiters(None)
        response.success = True
        response.message = f'aborting {self.stage} after {self.experiments_done} experiments'
        return response


def _parameter(name: str, value) -> Parameter:
    if isinstance(value, np.ndarray):
        value = [float(v) for v in value]
    if isinstance(value, list) and not value:
        # The only empty list the controller takes is free_joints (strings).
        return Parameter(name, Parameter.Type.STRING_ARRAY, [])
    return Parameter(name, value=value)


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
