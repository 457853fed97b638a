"""The identifier's count of the joint states a record lost on the way (core, no ROS)."""

from natosc_ros.core.identification.timing import arm_step, lost_states
import numpy as np


def test_a_record_with_every_state_lost_none():
    """Stamps 1 ms apart for 2 s: nothing lost, the step is 1 ms."""
    t = 12.0 + 1e-3 * np.arange(2001)
    step = arm_step(np.diff(t))
    lost = lost_states(t, step)
    assert lost == 0
    assert step == 1e-3


def test_states_lost_at_random_are_counted_even_when_most_are_gone():
    """Four in five states dropped at random: the count is the drops, the step still 1 ms."""
    rng = np.random.default_rng(3)
    steps = np.arange(2001)
    kept = np.sort(np.concatenate([[0, 2000], rng.choice(np.arange(1, 2000), 399,
                                                         replace=False)]))
    t = 5.0 + 1e-3 * steps[kept]
    # With most states gone the median interval is several steps: the count must not use it.
    assert np.median(np.diff(t)) > 2e-3
    step = arm_step(np.diff(t))
    lost = lost_states(t, step)
    assert lost == 2001 - len(kept)
    assert abs(step - 1e-3) < 1e-12


def test_the_step_of_jittered_stamps_is_their_mean_interval():
    """Stamps 1 ms apart with 30 us of jitter, some lost: the step is 1 ms, not the shortest."""
    rng = np.random.default_rng(4)
    t = 1e-3 * np.arange(3000) + rng.uniform(-3e-5, 3e-5, 3000)
    t = np.delete(t, rng.choice(np.arange(1, 2999), 600, replace=False))
    step = arm_step(np.diff(t))
    lost = lost_states(t, step)
    assert abs(step - 1e-3) < 5e-6
    assert lost == 600
