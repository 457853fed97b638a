"""
The identifier's client of the arm: the controller's parameters and the simulator's services.

Every call is awaited in a coroutine on the node's reentrant callback group, so the executor
keeps running while it waits; a request that does not come back in time is cancelled by
:meth:`ArmClient.cancel_overdue` (the node's watchdog timer calls it) and asked again once. On
a real arm there is no simulator: the controller's ``hold`` alone places the arm.
"""

import re
import time
from typing import Callable, List, Optional, Sequence

import numpy as np
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.task import Future
from std_srvs.srv import Trigger

from .core import NatoscError

#: How long a call waits for a service of the controller or the simulator to appear [s].
DISCOVERY_TIMEOUT = 30.0


class StageError(NatoscError):
    """A stage cannot go on (a refused parameter, a dead arm, an abort)."""


class Aborted(StageError):
    """The user called ~/abort."""


class ArmClient:
    """Sets the controller's parameters and places the simulated arm, without blocking."""

    def __init__(self, node: Node, controller: str, sim: str, group,
                 aborted: Callable[[], bool]):
        """
        Create the service clients.

        :param node: The node the clients and timers belong to.
        :param controller: Name of the controller node.
        :param sim: Name of the simulator node; empty on a real arm.
        :param group: The callback group of the clients (reentrant).
        :param aborted: Says whether the user asked to abort.
        """
        self.node = node
        self._group = group
        self._aborted = aborted
        self.controller = node.create_client(
            SetParametersAtomically, f'/{controller}/set_parameters_atomically',
            callback_group=group)
        self.sim_parameters = (node.create_client(
            SetParameters, f'/{sim}/set_parameters', callback_group=group) if sim else None)
        self.controller_values = node.create_client(
            GetParameters, f'/{controller}/get_parameters', callback_group=group)
        self.sim_values = (node.create_client(
            GetParameters, f'/{sim}/get_parameters', callback_group=group) if sim else None)
        self.reset = (node.create_client(Trigger, f'/{sim}/reset', callback_group=group)
                      if sim else None)
        self._deadlines: List[tuple] = []
        self._sim_start: Optional[list] = None

    @property
    def has_simulator(self) -> bool:
        """
        Tell whether a simulator answers.

        :return: True if its parameter service is there.
        """
        return self.sim_parameters is not None and self.sim_parameters.service_is_ready()

    async def sleep(self, seconds: float) -> None:
        """
        Wait without blocking the executor (a one-shot timer resolves a future).

        :param seconds: How long [s].
        """
        future = Future()

        def wake():
            timer.cancel()
            future.set_result(None)

        timer = self.node.create_timer(seconds, wake, callback_group=self._group)
        await future
        self.node.destroy_timer(timer)

    async def call(self, client, request, what: str, timeout: float = 5.0,
                   attempts: int = 2):
        """
        Call a service without blocking; fail the stage if it does not answer in time.

        :param client: The service client.
        :param request: The request.
        :param what: What the service is, for the error.
        :param timeout: How long one attempt may take [s].
        :param attempts: How many times to ask.
        :return: The response.
        :raises StageError: If the service is not there or does not answer.
        """
        deadline = time.monotonic() + DISCOVERY_TIMEOUT
        while not client.service_is_ready():
            # Nodes started together discover each other within a second or so, several on a
            # loaded machine.
            if time.monotonic() > deadline or self._aborted():
                raise StageError(f'{what} ({client.srv_name}) is not there')
            await self.sleep(0.1)
        for _ in range(attempts):
            # A request sent while a restarted server is still being matched (a killed one
            # stays discoverable for a while) is lost: ask again.
            future = client.call_async(request)
            self._deadlines.append((time.monotonic() + timeout, future))
            response = await future
            if not future.cancelled() and response is not None:
                return response
            if self._aborted():
                break
        raise StageError(f'{what} ({client.srv_name}) did not answer in {attempts} x '
                         f'{timeout} s')

    def cancel_overdue(self) -> None:
        """Cancel the calls past their deadline (their coroutine then asks again or fails)."""
        now = time.monotonic()
        for deadline, future in self._deadlines:
            if now > deadline and not future.done():
                future.cancel()
        self._deadlines = [(d, f) for d, f in self._deadlines if not f.done()]

    async def set_controller(self, attempts: int = 2, **values) -> None:
        """
        Set controller parameters atomically.

        :param attempts: How many times to ask.
        :param values: Parameter name to value (numpy arrays are sent as lists).
        :raises StageError: If the controller refuses them, with its reason.
        """
        request = SetParametersAtomically.Request(parameters=[
            controller_parameter(name, value).to_parameter_msg()
            for name, value in values.items()])
        response = await self.call(self.controller, request, 'the controller',
                                   attempts=attempts)
        if not response.result.successful:
            raise StageError(f'the controller refused {sorted(values)}: '
                             f'{response.result.reason}')

    async def set_initial_positions(self, start: Sequence[float]) -> None:
        """
        Tell the simulator where its reset puts the arm (once per new pose).

        :param start: Joint positions [rad].
        """
        start = [float(v) for v in start]
        if not self.has_simulator or self._sim_start == start:
            return
        request = SetParameters.Request(parameters=[Parameter(
            'initial_positions', value=start).to_parameter_msg()])
        await self.call(self.sim_parameters, request, 'the simulator')
        self._sim_start = start

    async def pace_simulator(self, rate: float) -> None:
        """
        Ask a lockstep simulator to step at most ``rate`` times per wall second.

        While the arm is only held (a plan or a fit in the worker), a lockstep loop that runs
        as fast as it can takes both cores from the worker; a real arm runs at its own rate
        and has no such parameter. Does nothing without a simulator.

        :param rate: Steps per second of wall time [1/s]; 0: as fast as commands come.
        :raises StageError: If the simulator does not answer.
        """
        if not self.has_simulator:
            return
        request = SetParameters.Request(parameters=[Parameter(
            'lockstep_rate', value=float(rate)).to_parameter_msg()])
        await self.call(self.sim_parameters, request, 'the simulator')

    async def parameters_of(self, client, names: Sequence[str]) -> Optional[dict]:
        """
        Read another node's parameters.

        :param client: Its ``get_parameters`` client (:attr:`controller_values`,
            :attr:`sim_values`).
        :param names: The parameters.
        :return: Name to value (None for one it does not declare), or None if the client is
            the simulator's and no simulator is there.
        :raises StageError: If the node does not answer.
        """
        if client is None or (client is self.sim_values and not client.service_is_ready()):
            return None
        response = await self.call(client, GetParameters.Request(names=list(names)),
                                   'the parameters')
        return {name: parameter_value_to_python(value)
                for name, value in zip(names, response.values)}

    async def reset_arm(self) -> Optional[float]:
        """
        Put the simulated arm at rest at its initial positions.

        :return: The stamp of the reset's state [s] if a simulator did; None on a real arm.
        :raises StageError: If the reset fails or does not say its stamp.
        """
        if self.reset is None or not self.reset.service_is_ready():
            return None
        response = await self.call(self.reset, Trigger.Request(), 'the reset')
        if not response.success:
            raise StageError(f'{self.reset.srv_name}: {response.message}')
        # sim_node ends its answer with the stamp of the state it published at rest.
        found = re.search(r'stamp (\d+)\.(\d{9})$', response.message)
        if found is None:
            raise StageError(f'{self.reset.srv_name} did not say the stamp of its state: '
                             f'{response.message!r}')
        return int(found.group(1)) + int(found.group(2)) * 1e-9


def controller_parameter(name: str, value) -> Parameter:
    """
    Make a controller parameter of the type the controller declares.

    :param name: The parameter.
    :param value: Its value; numpy arrays become lists of floats.
    :return: The parameter.
    """
    if isinstance(value, np.ndarray):
        value = [float(v) for v in value]
    if isinstance(value, list) and not value:
        # The only empty list the controller takes is free_joints (strings).
        return Parameter(name, Parameter.Type.STRING_ARRAY, [])
    return Parameter(name, value=value)
