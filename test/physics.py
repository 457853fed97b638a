"""
Independent physics of the planar bar arms, written from the textbook, not from the code.

Positions are absolute link angles ``phi_i = q_1 + ... + q_i`` from the upward vertical;
positive turns +z towards +x. Gravity acts along -z.
"""

import numpy as np


def planar_holding_torque(q, lengths, masses, coms, gravity=9.81):
    """Torque [N.m] that holds a planar arm still at q [rad] (coms: along, across [m])."""
    q = np.asarray(q, dtype=float)
    phi = np.cumsum(q)
    n = q.size
    joint_x = np.concatenate([[0.0], np.cumsum(np.asarray(lengths) * np.sin(phi))])
    com_x = np.array([joint_x[i] + coms[i][0] * np.sin(phi[i]) + coms[i][1] * np.cos(phi[i])
                      for i in range(n)])
    tau = np.zeros(n)
    for j in range(n):
        # Gravity's moment about joint j (axis +y): r x F with F = (0, 0, -m g).
        pull = sum(masses[i] * gravity * (com_x[i] - joint_x[j]) for i in range(j, n))
        tau[j] = -pull
    return tau


def bar_inertia_about_joint(mass, length):
    """Moment of inertia [kg.m^2] of a slender bar about one end."""
    return mass * length ** 2 / 3.0


def crossing_times(t, x):
    """Return the times [s] at which x changes sign, linearly interpolated."""
    t = np.asarray(t)
    x = np.asarray(x)
    idx = np.nonzero(np.signbit(x[1:]) != np.signbit(x[:-1]))[0]
    return t[idx] - x[idx] * (t[idx + 1] - t[idx]) / (x[idx + 1] - x[idx])


def measured_period(t, x):
    """Mean period [s] of an oscillation about zero, from its zero crossings."""
    times = crossing_times(t, x)
    assert times.size >= 3, 'fewer than one full period recorded'
    return 2.0 * (times[-1] - times[0]) / (times.size - 1)


def planar_bar_base_parameters(links):
    """
    Compute MZR, MXR [kg.m] and ZZR [kg.m^2] of planar slender bars from their file values.

    ``MZR_k = m_k c_k + L_k sum_{i>k} m_i``, ``MXR_k = m_k c_across_k`` and
    ``ZZR_k = m_k (L_k^2 / 12 + c_k^2 + c_across_k^2) + L_k^2 sum_{i>k} m_i`` (a slender bar
    about its centre of mass, moved to the joint), with ``links`` the arm file's entries.
    """
    result = {}
    for k, link in enumerate(links):
        beyond = sum(other['mass'] for other in links[k + 1:])
        length, mass = link['length'], link['mass']
        along, across = link['com']
        result[f'MZR_{k + 1}'] = mass * along + length * beyond
        result[f'MXR_{k + 1}'] = mass * across
        result[f'ZZR_{k + 1}'] = (mass * (length ** 2 / 12.0 + along ** 2 + across ** 2)
                                  + length ** 2 * beyond)
    return result
