"""
The identifier node: runs the paper's experiments through the controller, measures, decides.

Each pose experiment moves the arm to its release on the controller's planned move, waits
until the states show it settled there (:mod:`.placement`), switches the controller to the
experiment's law, and records the joint states from the release on, as on a real arm; before
the first move and after the last record the arm goes to its park pose. ``poses_placement:
reset`` (and the paper's stages) place it with the controller's ``hold`` and the simulator's
``/sim/reset``, exactly and at rest: a shortcut only a simulator offers. Services start a
stage; a stage never blocks the executor: every wait is an ``await`` in a coroutine callback.
"""

from concurrent.futures import ProcessPoolExecutor
import dataclasses
import math
import multiprocessing
from pathlib import Path
import signal
import threading
import time
import traceback
from typing import Dict, List, Optional

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from . import identifier_parameters
from .arm_client import Aborted, ArmClient, DISCOVERY_TIMEOUT, StageError
from .core import default_initial_positions, find_config, load_arm, NatoscError
from .core.dynamics.control import friction_dwell
from .core.dynamics.model import build_model, Factors
from .core.dynamics.motion_peaks import largest, preview_summary
from .core.dynamics.moves import move_limits, nearest, tour_seconds
from .core.identification.experiments import Record
from .core.identification.planning import plan_choices
from .core.identification.stage import PoseStage
from .core.identification.strategy import Identification
from .core.identification.timing import lost_states, sample_interval
from .core.identification.workers import follow_parent
from .core.paper.stage import paper_search, PaperStage
from .core.results.files import append_jsonl, new_run_directory, to_json, write_trace
from .core.results.progress import Progress
from .core.results.run_records import file_digest, RunInfo, RunRecords
from .core.stages import Run, Stage, StageFailed
from .identified_files import (uniform_bars_warning, write_paper_results, write_plots,
                               write_pose_results)
from .node_tools import run_node, torque_interface, warn_unknown_parameters
from .placement import Placer
from .recorder import StateRecorder

STAGES = ('gravity', 'inertia')
#: Share of a record's states the identifier may lose before it warns [-].
LOST_SHARE = 0.01
#: Lockstep steps per wall second while the arm is only held (a plan or a fit runs): the
#: arm's time runs on, its loop no longer takes both cores from the worker [1/s].
IDLE_RATE = 100.0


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
        #: What the arm adds to every command; the controller's and the simulator's must agree.
        self.interface = torque_interface(self, self.arm)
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
        self._run_dir: Optional[Path] = None
        self._records: Optional[RunRecords] = None
        self._stage_now: Optional[Stage] = None
        self._progress = Progress('', 0)
        self._numbers: Dict[str, int] = {}
        self._record_wall = 0.0
        self._identification: Optional[Identification] = None
        self._worker: Optional[ProcessPoolExecutor] = None
        identifier_parameters.validate(self)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        group = self._group = ReentrantCallbackGroup()
        controller = p('controller').value
        sim = p('sim_node').value
        self.client = ArmClient(self, controller, sim, group, lambda: self._abort)
        self.placer = Placer(self.client, self.recorder, self.arm.joint_names,
                             lambda: self._abort)
        model = build_model(self.arm)
        self.move_limits = move_limits(self.arm, model.lowerPositionLimit,
                                       model.upperPositionLimit)
        self._park: Optional[np.ndarray] = None
        self._last_move = None
        self.experiment_publisher = self.create_publisher(String, '~/experiments', 100)
        self.progress_publisher = self.create_publisher(String, '~/progress', 10)
        self.event_subscription = self.create_subscription(
            String, f'/{controller}/events', self.recorder.on_controller_event,
            QoSProfile(depth=20, durability=DurabilityPolicy.TRANSIENT_LOCAL),
            callback_group=group)
        self.state_subscription = self.create_subscription(
            JointState, '/joint_states', self.recorder.on_joint_state, 1000,
            callback_group=group)
        # The commands as they passed go into the records' bag beside the states.
        self.command_subscription = self.create_subscription(
            Float64MultiArray, '/effort_controller/commands', self.recorder.on_command, 1000,
            callback_group=group)
        self.stage_services = [
            self.create_service(Trigger, '~/identify_gravity', self._on_identify_gravity,
                                callback_group=group),
            self.create_service(Trigger, '~/identify_inertia', self._on_identify_inertia,
                                callback_group=group),
            self.create_service(Trigger, '~/identify', self._on_identify, callback_group=group),
            self.create_service(Trigger, '~/preview', self._on_preview, callback_group=group),
            self.create_service(Trigger, '~/sweep', self._on_sweep, callback_group=group),
            self.create_service(Trigger, '~/abort', self._on_abort, callback_group=group),
        ]
        self.timer = self.create_timer(0.5, self._on_watchdog_timer, callback_group=group)
        warn_unknown_parameters(self)
        placement = p('poses_placement').value
        self.get_logger().info(
            f'arm {self.arm.name!r}, controller /{controller}, placement: '
            + ('planned moves' if placement == 'move' else
               f'hold{" + /" + sim + "/reset" if sim else " (no simulator: no reset)"}'))

    def _vector(self, name: str, default: np.ndarray) -> np.ndarray:
        value = identifier_parameters.array(self, name)
        if not value:
            return np.array(default, dtype=float)
        array = np.array(value, dtype=float)
        if array.shape != (self.arm.dof,) or not np.all(np.isfinite(array)):
            raise NatoscError(f'{name} must be {self.arm.dof} finite values, got {list(value)}')
        return array

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        # Settings are built per call, so a change applies from the next call on; one that
        # would make the next call fail is refused now, with the reason.
        try:
            identifier_parameters.validate(self, {p.name: p.value for p in parameters})
        except NatoscError as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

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

    @property
    def _moves(self) -> bool:
        """Tell whether this call places the arm by planned moves (no reset)."""
        return (self.get_parameter('strategy').value == 'poses'
                and self.get_parameter('poses_placement').value == 'move')

    def _placement_gains(self) -> dict:
        """Give the law that moves and places the arm: a stiff hold, friction compensated."""
        omega = self.get_parameter('placement_omega').value
        # Uncompensated, a light link sticks at the move's start until the hold's error
        # outgrows its friction, then catches up at up to twice the reference's acceleration
        # (2.3-3.9 rad/s^2 measured, on moves planned at 1.5). The friction stated for the
        # plan is compensated as the move plans it (brought in while the reference rests).
        coulomb = float(self.get_parameter('poses_coulomb').value)
        return {'hold_kp': omega * omega, 'hold_kv': 2.0 * omega,
                'coulomb_compensation': [coulomb] * self.arm.dof}

    async def _move_to(self, pose: np.ndarray, amplitude: float, to: str, **values) -> None:
        """Move the arm to a pose on a planned move, wait until it has settled, log it."""
        self._report('moving')
        self.placer.forget_moves()
        try:
            await self.placer.place(pose, amplitude,
                                    self.get_parameter('settle_timeout').value, **values)
        finally:
            self._last_move = self.placer.forget_moves()
            self._log_move(to, self._last_move)

    def _log_move(self, to: str, peaks) -> None:
        """Keep what a placement's moves measured in moves.jsonl, beside the experiments."""
        if peaks is None or self._run_dir is None:
            return
        entry = {'to': to, **peaks.to_dict()}
        append_jsonl(self._run_dir / 'moves.jsonl', entry)
        limits = self.move_limits
        share = peaks.velocity / limits.velocity
        effort = ('' if peaks.effort is None else
                  f', peak effort {np.max(peaks.effort / limits.effort):.2f} of the limit')
        self.get_logger().info(
            f'moved to {to} in {peaks.seconds:.2f} s, peak velocity {share.max():.2f} of the '
            f'limit ({limits.names[int(np.argmax(share))]}){effort}')

    async def _place(self, gravity, inertia, kp, start: np.ndarray, amplitude: float = 0.0,
                     label: str = '', **extra) -> None:
        values = dict(gravity_factors=gravity, inertia_factors=inertia, kp=kp, free_joints=[],
                      fall_limit=self.get_parameter('fall_limit').value, **extra)
        if self._moves:
            values.update(self._placement_gains())
            # The hold's steady error (the model error over the hold gain) stays in the
            # record's start, which the fit estimates.
            await self._move_to(start, amplitude, label, **values)
            self._report('experiment')
            return
        # Hold the arm at the release with this experiment's model; the hold's steady
        # error is what a simulator's reset removes.
        await self._set_controller(mode='hold', q0=start, **values)
        await self._wait_states(self.get_parameter('settle_updates').value)
        await self.client.set_initial_positions(start)
        # At rest at the start under the hold: what the arm does until the reset after the
        # release is then the experiment's own first swing, which was planned not to fall.
        # The hold takes up the command a delayed interface still had queued from before the
        # reset (the hold's answer to an arm still far from the start, up to the effort
        # limit): two states after it a Panda's joint 3 was released at 3.2 rad/s, past the
        # velocity guard.
        if await self.client.reset_arm() is not None:
            await self._wait_states(self.get_parameter('settle_updates').value)

    def _save_trace(self, t: np.ndarray, q: np.ndarray, dq: np.ndarray) -> None:
        folder = self._run_dir / 'traces'
        folder.mkdir(exist_ok=True)
        write_trace(folder / f'experiment_{self.experiments_done:03d}.csv', t, q, dq,
                    self.arm.joint_names)

    async def _record_seconds(self, seconds: float, label: str, watched: np.ndarray,
                              fall_center: np.ndarray, fall_limit: float,
                              first: Optional[float] = None, still: float = 0.0):
        """Record a released experiment: (t [s], q [rad], dq [rad/s], effort [N.m] or None)."""
        # Recording starts when the controller has confirmed the release, so that no state
        # of the hold is taken for part of the oscillation (the answer can take a while), and
        # lasts `seconds` of the arm's time (its stamps), however many messages that is.
        self.recorder.start(seconds, watched, fall_center, fall_limit, first, still)
        started = time.monotonic()
        try:
            await self._wait_states(math.inf)
        finally:
            trace = self.recorder.stop()
            # The recording's own wall time: beside its simulated seconds it says whether the
            # loop kept the arm's clock (wall_seconds adds placement and analysis).
            self._record_wall = time.monotonic() - started
        # A record the guard ended early is a fall, which the strategy replaces: it needs a
        # record of a few states only.
        if len(trace) < (3 if self.recorder.fell else 10):
            cause = f' ({self.recorder.fall_cause})' if self.recorder.fall_cause else ''
            raise StageError(f'only {len(trace)} joint states recorded{cause}')
        t = np.array([sample[0] for sample in trace])
        q = np.array([sample[1] for sample in trace])
        dq = np.array([sample[2] for sample in trace])
        effort = None
        if all(sample[3] is not None for sample in trace):
            effort = np.array([sample[3] for sample in trace])
        self._last_trace = (t, q, label)
        return t, q, dq, effort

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

    async def _execute(self, run: Run) -> Record:
        """Place the arm, release it into the run's mode, record it; save the trace."""
        publishers = self.count_publishers('/joint_states')
        if publishers > 1:
            # Not a refusal: a killed arm's publisher stays in the graph for a while after a
            # restart. Two live arms show in the states: a record refuses a clock that goes
            # back (StateRecorder).
            self.get_logger().warning(
                f'/joint_states has {publishers} publishers: if another arm or simulator is '
                'on this ROS domain, stop it', throttle_duration_sec=10.0)
        gains = {} if run.hold_gains is None else {'hold_kp': run.hold_gains[0],
                                                   'hold_kv': run.hold_gains[1]}
        await self._place(run.gravity_factors, run.inertia_factors, run.kp, start=run.start,
                          amplitude=float(np.max(np.abs(run.start - run.q0))),
                          label=run.label, estimates_file='', **gains)
        free = [] if run.free.all() else [
            name for name, on in zip(self.arm.joint_names, run.free) if on]
        compensation = (run.coulomb_compensation if run.coulomb_compensation is not None
                        else np.zeros(self.arm.dof))
        await self._release_to(mode=run.mode, q0=run.q0, kp=run.kp, kv=run.kv,
                               free_joints=free, coulomb_compensation=compensation,
                               coulomb_velocity=run.coulomb_velocity)
        # A simulator resets the arm again now, at rest at the start: the controller answers
        # the reset's state with the experiment's law, and the record starts at that state,
        # the same in every run (the wall time the release took no longer shifts it).
        first = None if self._moves else await self.client.reset_arm()
        t, q, dq, effort = await self._record_seconds(run.seconds, run.label, run.free,
                                                      run.fall_center, run.fall_limit, first,
                                                      run.still)
        self.experiments_done += 1
        self._save_trace(t, q, dq)
        return run.record(t, q, dq, self.recorder.fell, effort=effort,
                          cause=self.recorder.fall_cause)

    async def _drive(self, stage: Stage) -> str:
        """Run a stage: the one loop every strategy's stages go through."""
        progress = self._progress
        progress.enter(stage.name)
        self._stage_now = stage
        entries = []
        held_at = None
        while True:
            # The plan before the first run; after a fall, maybe a re-plan.
            job = stage.prepare_job()
            if job is not None:
                self._report('planning')
                # Heavy numerics in the worker process: a thread would share the interpreter
                # lock with this node's 1 kHz state loop.
                try:
                    stage.prepared(await self._while_held(job))
                except NatoscError as err:
                    raise StageFailed(f'no experiment plan: {err}') from None
                self._log_plan(stage)
            progress.plan(stage.planned)
            if self._moves and isinstance(stage, PoseStage):
                stage.position = self.placer.position()
                stage.move_velocity = self.move_limits.planned_velocity
            run = stage.propose()
            if run is None:
                break
            wall = time.monotonic()
            self._report('experiment')
            record = await self._execute(run)
            entry, line = await self._in_thread(stage.tell, run, record)
            t = record.t
            # The arm's own steps (its stamps), whatever the arm file's time_step says.
            period = sample_interval([record])
            # To the nanosecond of a stamp: the same in every lockstep run.
            span = float(np.round(t[-1] - t[0], 9))
            progress.experiment_done(span, time.monotonic() - wall)
            lost = lost_states(t, period)
            if lost > LOST_SHARE * (len(t) + lost):
                # The fit replays a record by its stamps, but the compensation and the measured
                # velocities between two states it never saw are guesses: figures that look
                # like an arm's, and the moves' peaks and the validation torque wrong.
                self.get_logger().warning(
                    f'{run.label}: {lost} of {len(t) + lost} joint states lost on the way to '
                    f'the identifier (the arm steps every {period * 1e3:.3g} ms): it falls '
                    'behind the arm; give it a core, or run a simulated arm slower '
                    '(real_time_factor)')
            entry = {'experiment': self.experiments_done, 'planned': progress.planned,
                     'stage': run.stage, 'label': run.label, **entry,
                     'updates': int(round(span / period)),
                     'samples': len(t), 'lost_states': lost,
                     'fell': record.fell and 'kept_after_guard' not in entry,
                     'simulated_seconds': span,
                     'record_wall_seconds': self._record_wall,
                     'wall_seconds': time.monotonic() - wall}
            append_jsonl(self._run_dir / 'experiments.jsonl', entry)
            self._records.add(entry, t, record.q, record.dq, record.effort,
                              *self.recorder.commands(t[0], t[-1]))
            self.experiment_publisher.publish(String(data=to_json(entry)))
            entries.append(entry)
            of = f' of {progress.planned}' if progress.planned else ''
            left = progress.seconds_left()
            self.get_logger().info(
                f'{run.stage} experiment {self.experiments_done}{of} ({run.label}): {line}; '
                f'{progress.simulated:.1f} s recorded'
                + (f', about {left:.0f} s of experiments left' if left else ''))
            held_at = None if record.fell else run.q0
            if record.fell and run.hold_after_fall is not None:
                # The fall guard holds the arm where it caught it; this stage wants it back.
                await self._set_controller(mode='hold', q0=run.hold_after_fall)
        job = stage.result_job()
        if isinstance(stage, PoseStage):
            # Before the fit: a fit that fails, or is stopped, leaves the records to refit.
            await self._keep_records()
        if self._moves and self._park is not None:
            # The fit takes up to minutes: the arm waits at its park pose, brought there on a
            # planned move from wherever the last record left it.
            await self._move_to_park()
        elif job is not None and held_at is not None:
            # The fit takes up to minutes: the arm waits held at the last pose, not swinging
            # undamped under the last experiment's law (the Panda's wrist drifted into the
            # fall guard that way).
            await self._set_controller(mode='hold', q0=held_at)
        self._report('fitting')
        summary = (stage.finished(await self._while_held(job)) if job is not None
                   else await self._in_thread(stage.result))
        await self._plots(stage, entries)
        return summary

    async def _while_held(self, job):
        """Run a heavy job in the worker while the arm is held; a simulator slows down."""
        await self.client.pace_simulator(IDLE_RATE)
        try:
            return await self._in_process(job[0], *job[1])
        finally:
            try:
                await self.client.pace_simulator(0.0)
            except StageError as err:
                # The next experiment's placement fails with the cause if the arm is gone.
                self.get_logger().warning(f'could not set the simulator back: {err}')

    def _report(self, phase: str) -> None:
        """Say where the run is, on ~/progress (the log says it per experiment)."""
        self._progress.switch(phase)
        self.progress_publisher.publish(String(data=to_json(self._progress.as_dict())))

    def _log_plan(self, stage: Stage) -> None:
        plan = getattr(stage, 'plan', None)
        if plan is not None:
            again = (f' again after a fall ({plan.done} recorded before)' if plan.done
                     else '')
            wanted = self.get_parameter('poses_experiments').value
            fewer = not plan.done and len(plan.experiments) < wanted
            if fewer:
                again = f' of {wanted} asked: no more candidate poses are admissible'
            say = self.get_logger().warning if fewer else self.get_logger().info
            left = plan.experiments[plan.done:]
            seconds = sum(e.duration for e in left)
            moves = ''
            if self._moves and self.placer.position() is not None:
                gains = self._placement_gains()
                tour = tour_seconds(self.placer.position(), [e.start for e in left],
                                    self.move_limits, end=self._park,
                                    dwell=friction_dwell(gains['coulomb_compensation'],
                                                         gains['hold_kp']))
                moves = f' and about {tour:.0f} s of moves'
            chosen = plan_choices(plan.settings) if plan.settings is not None else ''
            say(f'{stage.name}: {len(left)} experiments planned{again} ({seconds:.0f} s of '
                f'records{moves}), information rank {plan.rank}, condition number '
                f'{plan.condition:.3g}' + (f'; {chosen}' if chosen else ''))

    def _interface_arm(self):
        """Give the arm with the time step its joint states come at, which plans are for."""
        period = self.recorder.period()
        if period is None or math.isclose(period, self.arm.time_step, rel_tol=1e-3):
            return self.arm
        # A sampled law's lag grows with its period: a plan for 10 ms would misjudge a 1 kHz
        # arm's swings (and the reverse).
        self.get_logger().info(
            f'joint states come every {period * 1e3:.4g} ms, not the arm file time_step '
            f'{self.arm.time_step * 1e3:.4g} ms: planning for {period * 1e3:.4g} ms')
        return dataclasses.replace(self.arm, time_step=period)

    def _stages(self, name: str) -> List[Stage]:
        """Build the stages of a call from the parameters and what earlier calls found."""
        p = self.get_parameter
        strategy = p('strategy').value
        if name == 'sweep':
            stage = p('sweep_stage').value
            return [self._paper_stage(stage, identifier_parameters.array(self, 'sweep_factors'),
                                      name=f'sweep_{stage}')]
        if strategy == 'poses':
            return [PoseStage(self._interface_arm(), identifier_parameters.pose_settings(
                self, interface=self.interface))]
        wanted = {'identify_gravity': ['gravity'], 'identify_inertia': ['inertia'],
                  'identify': ['gravity', 'inertia']}[name]
        return [self._paper_stage(stage) for stage in wanted]

    def _paper_stage(self, stage: str, factors=None, name=None) -> PaperStage:
        p = self.get_parameter
        search = factors if factors is not None else paper_search(
            stage, p('kp').value, p('gravity_start').value, p('gravity_coarse_step').value,
            p('gravity_fine_step').value, p('inertia_start').value, p('inertia_step').value)
        return PaperStage(self.arm, stage, search,
                          p(f'{stage}_updates').value * self.arm.time_step, p('kp').value,
                          self.gravity_factors, self.inertia_factors, self.displacement,
                          self.center, p('fall_limit').value, p('still_tolerance').value,
                          name=name)

    def _adopt(self, stage: Stage) -> None:
        """Keep what a stage found for the next stage and the next call."""
        if isinstance(stage, PaperStage) and not stage.name.startswith('sweep'):
            if stage.stage == 'gravity':
                self.gravity_factors = stage.gravity_factors
            else:
                self.inertia_factors = stage.inertia_factors
        elif isinstance(stage, PoseStage):
            self._identification = stage.identification
            self.get_logger().info('poses: identified\n' + stage.table())

    async def _run(self, name: str, response: Trigger.Response) -> Trigger.Response:
        if self.stage is not None:
            response.success = False
            response.message = (f'busy: {self.stage} is running ({self.experiments_done} '
                                'experiments done); call ~/abort to stop it')
            return response
        self.stage, self._abort, self.experiments_done = name, False, 0
        self._identification = None
        self._stage_count = self.recorder.count
        self.recorder.last_state_wall = time.monotonic()
        summary = []
        self._run_dir = self._records = self._stage_now = None
        self._progress = Progress(name, 1)
        self._numbers = {}
        try:
            self._run_dir = new_run_directory(self.get_parameter('results_dir').value, name)
            self._records = RunRecords(self._run_dir, self.arm.joint_names)
            if self.get_parameter('strategy').value == 'poses' and name != 'sweep' and \
                    self.recorder.period() is None:
                # The plan is for the period the arm's states come at: wait for a few.
                await self._wait_states(21)
            await self._check_interface()
            stages = self._stages(name)
            self._progress.stages = len(stages)
            self._park = None
            if self._moves:
                await self._go_to_park()
            if not isinstance(stages[0], PoseStage):
                # The pose strategy places every release itself (from the joint limits).
                await self.client.set_initial_positions(self.displacement)
            if name == 'preview':
                response.success = True
                response.message = f'{await self._preview(stages[0])} in {self._run_dir}'
                self._report('done')
                return response
            for stage in stages:
                try:
                    summary.append(await self._drive(stage))
                except StageFailed as err:
                    raise StageError(str(err)) from None
                self._adopt(stage)
            await self._keep_records()
            path = self._write_identified(summary)
            warning = uniform_bars_warning(path)
            if warning:
                self.get_logger().warning(warning)
            if self._identification is not None:
                # The controller now runs on the identified link parameters, holding the arm
                # where it is (at the park pose after planned moves).
                here = self._park if self._park is not None else self.center
                await self._set_controller(mode='hold', q0=here,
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
            self._report('done')
        except Exception as err:  # noqa: B902 (a failed run must not take the node down)
            await self._keep_records()
            kept = self._kept()
            if not isinstance(err, (StageError, NatoscError)):
                # A bug or a numerical failure: say where, keep serving.
                self.get_logger().error(f'{name}: unexpected error\n{traceback.format_exc()}')
                err = StageError(f'{type(err).__name__}: {err}')
            if isinstance(err, Aborted):
                self.get_logger().warning(f'{name} aborted: {kept}')
                response.message = f'aborted after {self.experiments_done} experiments; {kept}'
            else:
                self.get_logger().error(f'{name} failed: {err}')
                # No prefix: success is false, and a client adds its own ("failed: ...").
                response.message = f'{err}; {kept}'
            response.success = False
            self._report('failed')
            await self._hold_where_it_is()
        finally:
            self.stage = None
        return response

    async def _check_interface(self) -> None:
        """Refuse, before the arm moves, a controller or simulator that adds other torques."""
        mine = _interface_key(self.get_parameter('command_interface').value,
                              self.get_parameter('vendor_model').value)
        names = ('command_interface', 'vendor_model')
        for node, client in ((self.get_parameter('controller').value,
                              self.client.controller_values),
                             (self.get_parameter('sim_node').value, self.client.sim_values)):
            values = await self.client.parameters_of(client, names)
            if values is None or values['command_interface'] is None:
                # No simulator, or a driver of its own that does not say.
                continue
            theirs = _interface_key(values['command_interface'], values['vendor_model'] or '')
            # A simulated robot always has its model; the controller must know it if the
            # identifier does, and not otherwise.
            compared = 1 if client is self.client.sim_values and not mine[1] else 2
            if theirs[:compared] != mine[:compared]:
                raise StageError(
                    f'the command interface differs: the identifier has command_interface '
                    f'{mine[0]!r}, vendor_model {mine[2]!r}; /{node} has {theirs[0]!r}, '
                    f'{theirs[2]!r}. The law would be sent with the wrong torque added: set '
                    'the same on every node (the presets config/franka_like.yaml, '
                    'kuka_like.yaml and ur_like.yaml do)')

    async def _keep_records(self) -> None:
        """Write the call's records as the run's bag, with what a refit needs beside it."""
        records, stage = self._records, self._stage_now
        if records is None or records.written or not records.records:
            return
        plan = getattr(stage, 'plan', None)
        arm_file = Path(find_config(self.get_parameter('arm').value)).resolve()
        try:
            info = RunInfo(arm=self.arm.name, arm_file=str(arm_file),
                           arm_sha256=file_digest(arm_file), joint_names=self.arm.joint_names,
                           strategy=self.get_parameter('strategy').value,
                           time_step=getattr(stage, 'arm', self.arm).time_step,
                           rank=plan.rank if plan is not None else 0,
                           condition=plan.condition if plan is not None else math.nan)
            bag = await self._in_thread(records.write, info, self._parameter_values())
        except (OSError, NatoscError, TypeError, ValueError) as err:
            # The run's result does not depend on its bag: say why there is none.
            self.get_logger().warning(f'the records could not be kept as a bag: {err}')
            return
        self.get_logger().info(f'records kept in {bag} (identify_offline refits them)')

    def _parameter_values(self) -> dict:
        """Give every parameter that has a value, as plain values."""
        values = {}
        for name, parameter in self.get_parameters_by_prefix('').items():
            value = parameter.value
            if value is None:
                continue
            values[name] = value if isinstance(value, (bool, int, float, str)) else list(value)
        return values

    def _kept(self) -> str:
        """Say what a failed call kept; remove its folder if it holds nothing."""
        folder = self._run_dir
        if folder is None:
            return 'nothing kept (no results folder)'
        try:
            # Nothing ran: an empty folder would only be one more to look through.
            folder.rmdir()
            return 'nothing kept'
        except OSError:
            return f'{self.experiments_done} experiments kept in {folder}'

    async def _hold_where_it_is(self) -> None:
        self._abort = False
        if not self.client.controller.service_is_ready():
            self.get_logger().error('the controller is gone: the arm is not held')
            return
        try:
            await self._set_controller(attempts=1, mode='hold', q0=self._last_position())
        except (StageError, NatoscError) as err:
            self.get_logger().error(f'could not hold the arm: {err}')

    async def _go_to_park(self) -> None:
        """Measure the noise where the arm is, and take it to its park pose."""
        self._last_move = None
        here = self.placer.position()
        if here is None:
            await self._wait_states(21)
            here = self.placer.position()
        self.placer.measure_noise()
        park = self.arm.park
        # Without a park pose in the arm file the arm waits where the call found it.
        self._park = here.copy() if park is None else np.array(park, dtype=float)
        if park is not None:
            await self._move_to_park()

    async def _move_to_park(self) -> None:
        """Move the arm to its park pose on the prior model, all joints held."""
        await self._move_to(self._park, 0.0, 'park', **self._prior_hold())

    def _prior_hold(self) -> dict:
        """Give the controller values of a move on the prior model, every joint held."""
        ones = np.ones(self.arm.dof)
        return dict(estimates_file='', free_joints=[], gravity_factors=ones,
                    inertia_factors=ones, **self._placement_gains())

    async def _preview(self, stage: PoseStage) -> str:
        """Plan, then move through every release pose and back to park, releasing none."""
        self._report('planning')
        try:
            stage.prepared(await self._while_held(stage.prepare_job()))
        except NatoscError as err:
            raise StageError(f'no experiment plan: {err}') from None
        self._log_plan(stage)
        left = list(stage.plan.experiments)
        velocity = self.move_limits.planned_velocity
        # The move to the park pose before the plan, if the arm file has one, counts too.
        peaks = [] if self._last_move is None else [self._last_move]
        while left:
            experiment = left.pop(nearest([e.start for e in left], self.placer.position(),
                                          velocity))
            # Settled as identify settles it: within the tolerance of this release.
            amplitude = float(np.max(np.abs(experiment.start - experiment.q0)))
            await self._move_to(experiment.start, amplitude, experiment.label,
                                **self._prior_hold())
            peaks.append(self._last_move)
        await self._move_to_park()
        peaks.append(self._last_move)
        return preview_summary(len(peaks), largest(peaks), self.move_limits)

    def _last_position(self) -> np.ndarray:
        here = self.placer.position()
        if here is not None:
            return here
        if self._last_trace is not None and len(self._last_trace[1]):
            return self._last_trace[1][-1]
        return self.center

    def _write_identified(self, summary: List[str]) -> Path:
        folder, arm = self._run_dir, self.arm
        if self._identification is not None:
            return write_pose_results(folder, arm, self._identification, summary)
        return write_paper_results(folder, arm, Factors(self.gravity_factors,
                                                        self.inertia_factors), summary)

    async def _plots(self, stage: Stage, entries: List[dict]) -> None:
        if not self.get_parameter('plots').value or not entries:
            return
        # A stage may refit an earlier stage's records: number them by the run's log (a
        # retry after a fall has its fallen namesake's label and a later number).
        self._numbers.update({entry['label']: entry['experiment'] for entry in entries})
        fitted = [(self._numbers.get(r.label, 0), r) for r in await self._in_thread(
            stage.fitted_records)]
        validation = tuple((self._numbers.get(label, 0), label, replay) for label, replay
                           in getattr(stage, 'validation_replays', tuple)())
        job = (write_plots, self._run_dir, self.arm.name, tuple(self.arm.joint_names),
               stage.name, entries if stage.plots else [], fitted, stage.parameter_values(),
               None, '', validation)
        try:
            # Drawing takes seconds on 7 joints: in the worker where the strategy has one
            # (beside a 1 kHz state loop); a planar arm's few panels take a thread less time
            # than starting a worker.
            if self._worker is not None:
                await self._in_process(*job)
            else:
                await self._in_thread(*job)
        except (OSError, ValueError) as err:
            self.get_logger().warning(f'no plots: {err}')

    # --- services -------------------------------------------------------------------------

    async def _on_identify_gravity(self, request, response):
        return await self._run_paper_stage('identify_gravity', response)

    async def _on_identify_inertia(self, request, response):
        return await self._run_paper_stage('identify_inertia', response)

    async def _run_paper_stage(self, name: str, response: Trigger.Response):
        if self.get_parameter('strategy').value != 'paper':
            response.success = False
            response.message = (
                f'{name} runs one stage of strategy paper; the pose strategy identifies '
                'gravity and inertia together: call ~/identify')
            return response
        return await self._run(name, response)

    async def _on_identify(self, request, response):
        return await self._run('identify', response)

    async def _on_preview(self, request, response):
        if not self._moves:
            response.success = False
            response.message = ('preview runs the planned moves of the pose strategy: set '
                                "strategy 'poses' and poses_placement 'move'")
            return response
        return await self._run('preview', response)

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
        return await self._run('sweep', response)

    def _on_abort(self, request, response):
        if self.stage is None:
            response.success, response.message = False, 'nothing is running'
            return response
        self._abort = True
        self.recorder.resolve(None)
        response.success = True
        response.message = f'aborting {self.stage} after {self.experiments_done} experiments'
        return response


def _interface_key(kind: str, vendor_model: str) -> tuple:
    """Give what identifies an interface: its kind and its vendor file's content."""
    if not vendor_model:
        return kind, '', ''
    path = Path(find_config(vendor_model))
    # Nodes may name one file by other paths (each from its own working directory).
    content = file_digest(path) if path.is_file() else str(path)
    return kind, content, vendor_model


def _ignore_interrupts() -> None:
    # Ctrl-C (or a SIGINT to the process group) stops the node; the node stops its worker.
    # A node killed outright cannot: then the worker ends itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    follow_parent()


def main(args=None) -> int:
    """
    Run the identifier until interrupted.

    :param args: Command line arguments for rclpy.
    :return: Process exit code: 0, or 1 if the arm or a parameter is invalid.
    """
    return run_node(IdentifierNode, 'identifier', args)
