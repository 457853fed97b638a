"""The installed executables: where ros2 run finds them, and how they start and stop."""

import os
from pathlib import Path
import signal
import subprocess
import sys

from ament_index_python.packages import get_package_prefix, PackageNotFoundError
import pytest
from sensor_msgs.msg import JointState

BIN = Path(sys.executable).parent


def installed_prefix() -> Path:
    os.environ['AMENT_PREFIX_PATH'] = os.pathsep.join(
        p for p in [os.environ.get('AMENT_PREFIX_PATH', ''), sys.prefix] if p)
    try:
        return Path(get_package_prefix('natosc_ros'))
    except PackageNotFoundError:
        pytest.skip('natosc_ros is not installed (make test installs it)')


def child_env():
    # The lib/ wrappers run `/usr/bin/env python3`: the venv's, as when it is activated.
    return dict(os.environ, PATH=f'{BIN}{os.pathsep}{os.environ["PATH"]}')


def test_ament_index_and_lib_executables_are_installed():
    """The package is in the ament index, its executables in lib/natosc_ros/."""
    prefix = installed_prefix()
    assert (prefix / 'share' / 'natosc_ros' / 'package.xml').is_file()
    assert (prefix / 'share' / 'natosc_ros' / 'config' / 'arm_2dof.yaml').is_file()
    for name in ('sim_node', 'controller', 'identifier', 'sim_with_controller'):
        assert os.access(prefix / 'lib' / 'natosc_ros' / name, os.X_OK), name


def test_sim_node_executable_publishes_and_exits_cleanly_on_sigint(ros):
    """lib/natosc_ros/sim_node publishes joint_states and exits 0 on Ctrl-C."""
    executable = installed_prefix() / 'lib' / 'natosc_ros' / 'sim_node'
    states = []
    listener = ros.node('listener')
    listener.create_subscription(JointState, '/joint_states', states.append, 10)
    process = subprocess.Popen(
        [str(executable), '--ros-args', '-p', 'arm:=arm_1dof.yaml', '-p',
         'watchdog_period:=0.05'], env=child_env(), start_new_session=True,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert ros.spin_until(lambda: len(states) > 0, timeout=20.0), 'no joint_states'
        assert states[0].name == ['joint_1']
    finally:
        os.killpg(process.pid, signal.SIGINT)
        output, _ = process.communicate(timeout=20)
    assert process.returncode == 0, output
    assert 'Traceback' not in output


@pytest.mark.parametrize('script', ['sim_node', 'controller', 'identifier',
                                    'sim_with_controller'])
def test_console_script_with_a_bad_arm_exits_1_with_the_reason(tmp_path, script):
    """Each console script refuses a bad arm file: exit 1, file and key named."""
    bad = tmp_path / 'broken.yaml'
    bad.write_text('links:\n  - {length: 0.25, mass: .nan, effort_limit: 5.0}\n')
    result = subprocess.run([str(BIN / script), '--ros-args', '-p', f'arm:={bad}'],
                            env=child_env(), capture_output=True, text=True, timeout=60)
    assert result.returncode == 1
    assert 'broken.yaml: links[0].mass: must be finite' in result.stderr + result.stdout
    assert 'Traceback' not in result.stderr
