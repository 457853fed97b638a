"""The pure core of natosc_ros: no rclpy, no simulator; numpy arrays in SI units."""

from .checks import all_finite
from .dynamics.arm import (arm_from_dict, ArmDescription, default_initial_positions, load_arm,
                           planar_urdf, PlanarLink, slender_bar_inertia)
from .exceptions import ArmFileError, CommandError, NatoscError
from .resources import find_config, share_directories

__all__ = [
    'ArmDescription', 'ArmFileError', 'CommandError', 'NatoscError', 'PlanarLink',
    'all_finite', 'arm_from_dict', 'default_initial_positions', 'find_config', 'load_arm',
    'planar_urdf', 'share_directories', 'slender_bar_inertia',
]
