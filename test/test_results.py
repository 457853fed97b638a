"""Result files: whole lines, atomic files, parameters the controller loads."""

import json
import os
import stat

from natosc_ros.core import find_config, load_arm
from natosc_ros.core.dynamics.model import ArmModel, Factors, load_estimates
from natosc_ros.core.results.files import (append_jsonl, identified_parameters, read_jsonl,
                                           write_atomic, write_identified, write_trace)
import numpy as np
import pytest
import yaml


def test_each_experiment_is_one_whole_line(tmp_path):
    """append_jsonl writes one line per record; NaN becomes null."""
    path = tmp_path / 'experiments.jsonl'
    for k in range(3):
        append_jsonl(path, {'experiment': k, 'omega': float('nan') if k == 1 else 0.5})
    lines = path.read_text().splitlines()
    assert len(lines) == 3 and json.loads(lines[1])['omega'] is None


def test_a_torn_last_line_is_skipped(tmp_path):
    """A log cut mid-line (a crash) reads back its whole lines only."""
    path = tmp_path / 'experiments.jsonl'
    append_jsonl(path, {'experiment': 1})
    with open(path, 'a') as handle:
        handle.write('{"experiment": 2, "om')
    assert read_jsonl(path) == [{'experiment': 1}]


def test_atomic_write_replaces_whole_and_leaves_no_temporary(tmp_path):
    """write_atomic leaves the new content and no temporary file beside it."""
    path = tmp_path / 'identified.yaml'
    path.write_text('old')
    write_atomic(path, 'new')
    assert path.read_text() == 'new' and os.listdir(tmp_path) == ['identified.yaml']


def test_identified_base_parameters_scale_with_the_factors():
    """MZR_k = f_g m c + f_g L sum m_beyond and ZZR_k = f_i ZZR_k, from the arm's values."""
    arm = load_arm(find_config('arm_2dof'))
    parameters = identified_parameters(arm, Factors(np.array([1.01, 0.99]),
                                                    np.array([1.05, 0.95])))
    base = parameters['base_parameters']
    assert base['MZR_1'] == pytest.approx(1.01 * (1.0 * 0.125 + 0.25 * 1.0))
    assert base['MZR_2'] == pytest.approx(0.99 * 0.125)
    assert base['ZZR_1'] == pytest.approx(1.05 * (0.25 ** 2 / 3.0 + 0.25 ** 2))
    assert base['ZZR_2'] == pytest.approx(0.95 * 0.25 ** 2 / 3.0)


def test_controller_loads_the_identified_file_and_gets_the_same_gravity(tmp_path):
    """identified.yaml as estimates_file reproduces the factored model's gravity torque."""
    arm = load_arm(find_config('arm_3dof'))
    factors = Factors(np.array([1.02, 0.98, 1.01]), np.ones(3))
    path = tmp_path / 'identified.yaml'
    write_identified(path, identified_parameters(arm, factors), header='test')
    assert yaml.safe_load(path.read_text())['arm'] == 'arm_3dof'
    loaded = ArmModel(arm, theta=load_estimates(path, arm))
    q = np.array([0.3, -0.4, 0.2])
    np.testing.assert_allclose(loaded.gravity(q), ArmModel(arm, factors=factors).gravity(q),
                               rtol=1e-12)


def test_a_trace_reads_back_to_the_last_digit(tmp_path):
    """A trace CSV has one header and every sample exactly, positions then velocities."""
    t = np.array([0.0, 0.01, 0.02])
    q = np.array([[0.1, -0.2], [0.10000000000000003, -0.2], [np.pi, 1e-300]])
    dq = -q
    write_trace(tmp_path / 'trace.csv', t, q, dq, ['a', 'b'])
    text = (tmp_path / 'trace.csv').read_text().splitlines()
    assert text[0] == 't,q_a,q_b,dq_a,dq_b'
    np.testing.assert_array_equal(np.loadtxt(text[1:], delimiter=','),
                                  np.column_stack([t, q, dq]))


def test_an_atomically_written_file_is_as_readable_as_the_log(tmp_path):
    """An atomically written result (identified.yaml, a trace) is 0644, not a temporary's 0600."""
    write_atomic(tmp_path / 'identified.yaml', 'a: 1\n')
    assert stat.S_IMODE((tmp_path / 'identified.yaml').stat().st_mode) == 0o644
