"""
The physics engines behind the simulated arm, chosen by name: one world interface for all.

Each engine is a :class:`~sim_node.driver.DriverWorld`, imported only when chosen, so that a
pybullet run never loads MuJoCo, nor the reverse.
"""

from importlib import import_module
from typing import Optional

from natosc_ros.core import ArmDescription, CommandError

from .driver import DriverWorld, WorldOptions

#: Engine name -> the module and class of its world; the first is the default.
ENGINES = {'pybullet': ('.world', 'ArmWorld'), 'mujoco': ('.mujoco_world', 'MujocoWorld')}


def open_world(engine: str, arm: ArmDescription, time_step: Optional[float] = None,
               options: WorldOptions = WorldOptions()) -> DriverWorld:
    """
    Build the simulated arm on an engine.

    :param engine: ``pybullet`` or ``mujoco``.
    :param arm: The arm to simulate.
    :param time_step: Physics time step [s]; None: the arm file's.
    :param options: Substeps, noise, friction, delay and the velocity read-out.
    :return: The world, at the paper's initial displacement.
    :raises CommandError: If the engine is unknown or an option out of range.
    :raises ArmFileError: If the engine cannot simulate a key of the arm file.
    """
    if engine not in ENGINES:
        raise CommandError(f'engine must be one of {tuple(ENGINES)}, got {engine!r}')
    module, name = ENGINES[engine]
    world = getattr(import_module(module, __package__), name)
    return world(arm, time_step=time_step, options=options)
