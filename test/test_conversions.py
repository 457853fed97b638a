"""JointState and command conversions, matched by joint name."""

import math

from natosc_ros.conversions import (command_stamp, effort_command_array,
                                    effort_command_message, EffortCommandWriter, from_time,
                                    joint_index, joint_state_arrays, joint_state_message,
                                    JointStateWriter, stamp_key, to_time)
from natosc_ros.core import all_finite, CommandError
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


def test_joint_state_writer_fills_what_the_builder_builds():
    """Each write equals a freshly built message, though the message object is reused."""
    writer = JointStateWriter(['a', 'b'])
    first = writer.write(1.5, np.array([0.1, 0.2]), np.array([1.0, 2.0]), np.array([3.0, 4.0]))
    second = writer.write(2.25, np.array([0.3, 0.4]), np.array([5.0, 6.0]),
                          np.array([7.0, 8.0]))
    assert second is first
    assert second == joint_state_message(['a', 'b'], 2.25, np.array([0.3, 0.4]),
                                         np.array([5.0, 6.0]), np.array([7.0, 8.0]))


def test_effort_command_writer_labels_the_stamp_it_answers():
    """A written command equals the built one and carries the answered stamp exactly."""
    writer = EffortCommandWriter()
    writer.write(np.array([1.0]), to_time(0.5))
    msg = writer.write(np.array([0.5, -0.25]), to_time(1.000000007))
    assert msg == effort_command_message(np.array([0.5, -0.25]), to_time(1.000000007))
    assert command_stamp(msg) == stamp_key(1.000000007) == (1, 7)


@pytest.mark.parametrize('values, finite', [([0.0, 1e300, -2.0], True),
                                            ([0.0, math.nan], False),
                                            ([math.inf, 0.0], False), ([], True)])
def test_all_finite_tells_nan_and_infinity(values, finite):
    """all_finite agrees with numpy's isfinite on NaN, infinities and large values."""
    array = np.array(values, dtype=float)
    assert all_finite(array) is finite is bool(np.all(np.isfinite(array)))
