r"""
sim_node and the controller in one process, on one executor.

A torque-controlled arm's driver and its joint-level controller share a computer and a
cycle; as separate Python processes on a small machine they contend for the cores at 1 kHz
and the loop falls behind its wall clock. Here they run as one: the simulated arm's 1 kHz
timer and the controller's answer to each state are callbacks of the same single-threaded
executor, while the identifier, whose analysis is slow, stays a process of its own. The
nodes keep their names, parameters, topics and services::

    sim_with_controller --ros-args --params-file config/real_arm.yaml \
        -p sim:arm:=arm_2dof_unequal.yaml -p controller:arm:=arm_2dof_unequal_prior.yaml
"""

from natosc_ros.controller import ControllerNode
from natosc_ros.node_tools import run_nodes

from .node import SimulatorNode


def main(args=None) -> int:
    """
    Run the simulated arm and the controller until interrupted.

    :param args: Command line arguments for rclpy.
    :return: Process exit code: 0, or 1 if a node could not start.
    """
    return run_nodes([SimulatorNode, ControllerNode], 'sim_with_controller', args)


if __name__ == '__main__':
    raise SystemExit(main())
