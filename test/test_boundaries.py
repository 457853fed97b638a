"""The identification suite never sees the simulator: a real arm replaces sim_node only."""

import ast
from pathlib import Path
import subprocess
import sys

import natosc_ros

FORBIDDEN = {'pybullet', 'pybullet_data', 'sim_node'}


def test_natosc_ros_sources_import_no_simulator():
    """No module under natosc_ros/ imports pybullet, pybullet_data or sim_node."""
    root = Path(natosc_ros.__file__).parent
    offenders = []
    for path in root.rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f'{path}: {n}' for n in names if n.split('.')[0] in FORBIDDEN]
    assert not offenders


def test_every_core_module_imports_without_rclpy_or_pybullet():
    """Importing every module of natosc_ros.core loads neither rclpy nor pybullet."""
    core = Path(natosc_ros.__file__).parent / 'core'
    modules = sorted('natosc_ros.' + '.'.join(path.relative_to(core.parent).with_suffix('')
                                              .parts).replace('.__init__', '')
                     for path in core.rglob('*.py'))
    assert 'natosc_ros.core.identification.strategy' in modules
    code = ('import importlib, sys\n'
            f'for name in {modules!r}: importlib.import_module(name)\n'
            'bad = {"rclpy", "pybullet"} & set(sys.modules); assert not bad, bad')
    subprocess.run([sys.executable, '-c', code], check=True)
