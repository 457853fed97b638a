r"""
sim_node and the controller in one process, on one executor.

A torque-controlled arm's driver and its joint-level controller share a computer and a
cycle; as separate Python processes on a small machine they contend for the cores at 1 kHz
and the loop falls behind its wall clock. Here they run as one, as ros2_control's controller
manager runs its controllers: in ``realtime`` the simulated arm's cycle thread calls the
controller with each state it publishes and applies the answer in the next step, with no
message between them (in ``lockstep`` they talk over the topics, on one executor). The
identifier, whose analysis is slow, stays a process of its own. The nodes keep their names,
parameters, topics and services; the controller publishes no commands in ``realtime``::

    sim_with_controller --ros-args --params-file config/real_arm.yaml \
        -p sim:arm:=arm_2dof_unequal.yaml -p controller:arm:=arm_2dof_unequal_prior.yaml
"""

import gc
from typing import Sequence

from natosc_ros.controller import ControllerNode
from natosc_ros.node_tools import run_nodes
from rclpy.node import Node

from .node import SimulatorNode


def couple(nodes: Sequence[Node]) -> None:
    """
    Put the controller in the simulated arm's cycle, when the arm runs on the wall clock.

    :param nodes: The simulator node, then the controller node.
    """
    sim, controller = nodes
    if sim.step_mode == 'realtime':
        sim.attach(controller.answer_in_process(sim.lock))
        # Everything built so far lives as long as the process: out of the collector's
        # sight, a collection no longer walks it inside a 1 ms cycle.
        gc.freeze()


def main(args=None) -> int:
    """
    Run the simulated arm and the controller until interrupted.

    :param args: Command line arguments for rclpy.
    :return: Process exit code: 0, or 1 if a node could not start.
    """
    return run_nodes([SimulatorNode, ControllerNode], 'sim_with_controller', args,
                     connect=couple)


if __name__ == '__main__':
    raise SystemExit(main())
