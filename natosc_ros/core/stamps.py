"""ROS stamps as numbers: seconds to integer nanoseconds and back, the same way everywhere."""

import math


def nanoseconds(seconds: float) -> int:
    """
    Give a time in integer nanoseconds, as ROS stamps and bags count it.

    :param seconds: Time [s].
    :return: Nanoseconds [ns], rounded to the nearest.
    """
    sec = math.floor(seconds)
    return int(sec) * 1_000_000_000 + int(round((seconds - sec) * 1e9))


def seconds(sec: int, nanosec: int) -> float:
    """
    Give a stamp's time in seconds, as every reader of the arm's states computes it.

    :param sec: Whole seconds [s].
    :param nanosec: Nanoseconds past them [ns].
    :return: Time [s].
    """
    return sec + nanosec * 1e-9
