"""Checks on the numbers of a 1 kHz loop, cheap enough to run on every state and command."""

import math

import numpy as np


def all_finite(values: np.ndarray) -> bool:
    """
    Tell whether every value is finite (no NaN, no infinity).

    Plain floats: on the few joints of an arm, ``np.isfinite(values).all()`` costs four
    times as much, on every state the controller reads and every command the arm takes.

    :param values: A vector of numbers.
    :return: True if all are finite.
    """
    return all(map(math.isfinite, values.tolist()))
