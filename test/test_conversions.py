"""JointState and command conversions, matched by joint name."""

import math

from natosc_ros.conversions import (effort_command_array, from_time, joint_index,
                                    joint_state_arrays, joint_state_message, to_time)
from natosc_ros.core import CommandError
import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray


def test_joint_state_is_read_by_name_not_by_order():
    """A message with the joints shuffled and an extra one reads in model order."""
    msg = JointState(name=['b', 'extra', 'a'], position=[2.0, 9.0, 1.0],
                     velocity=[20.0, 90.0, 10.0], effort=[0.2, 0.9, 0.1])
    index = joint_index(msg.name, ['a', 'b'])
    _, q, dq, tau = joint_state_arrays(msg, index)
    np.testing.assert_array_equal(q, [1.0, 2.0])
    np.testing.assert_array_equal(dq, [10.0, 20.0])
    np.testing.assert_array_equal(tau, [0.1, 0.2])


def test_missing_joint_is_named():
    """A joint of the arm absent from joint_states is named in the error."""
    with pytest.raises(CommandError, match="lacks joints \\['c'\\]"):
        joint_index(['a', 'b'], ['a', 'c'])


def test_joint_state_without_velocity_is_refused_with_the_reason():
    """A driver that publishes positions only is refused: velocities are not zeros."""
    msg = JointState(name=['a'], position=[1.0])
    with pytest.raises(CommandError, match='1 names but 0 velocities'):
        joint_state_arrays(msg, joint_index(msg.name, ['a']))


def test_joint_state_without_effort_reads_zero_effort():
    """A driver that publishes no effort gives zero efforts (the applied torque is unknown)."""
    msg = JointState(name=['a'], position=[1.0], velocity=[0.5])
    _, _, dq, tau = joint_state_arrays(msg, joint_index(msg.name, ['a']))
    assert dq.tolist() == [0.5] and tau.tolist() == [0.0]


def test_stamp_round_trip_keeps_nanoseconds():
    """Seconds to a stamp and back lose nothing at the ns level, also near a full second."""
    for seconds in [0.0, 0.01, 12.34, 99.9999999996]:
        assert from_time(to_time(seconds)) == pytest.approx(seconds, abs=1e-9)
        assert 0 <= to_time(seconds).nanosec < 1_000_000_000


def test_message_and_arrays_round_trip():
    """joint_state_message followed by joint_state_arrays gives back the arrays."""
    msg = joint_state_message(['a', 'b'], 1.5, np.array([0.1, 0.2]), np.array([1.0, 2.0]),
                              np.array([3.0, 4.0]))
    t, q, dq, tau = joint_state_arrays(msg, joint_index(msg.name, ['a', 'b']))
    assert t == 1.5 and q.tolist() == [0.1, 0.2] and tau.tolist() == [3.0, 4.0]


@pytest.mark.parametrize('data', [[1.0], [1.0, 2.0, 3.0], [math.nan, 0.0], [0.0, -math.inf]])
def test_bad_effort_command_is_refused_with_the_reason(data):
    """A wrong-length or non-finite command is refused, saying which."""
    with pytest.raises(CommandError, match='values|non-finite'):
        effort_command_array(Float64MultiArray(data=data), 2)
