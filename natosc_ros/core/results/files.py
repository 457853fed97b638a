"""
Result files: the experiments log, the identified parameters, the traces.

The log gets one JSON line per finished experiment, written whole and flushed to disk before
the next one starts, so a crash loses at most the experiment under way. Every other file is
written to a temporary file and renamed, so it is either the old or the new one, never half.
The plots are in :mod:`natosc_ros.core.results.plots`.
"""

import datetime
import json
import math
import os
from pathlib import Path
import tempfile
from typing import List, Mapping, Sequence

import numpy as np
import pinocchio as pin
import yaml

from ..dynamics.arm import ArmDescription
from ..dynamics.model import apply_factors, ArmModel, Factors, lumped_moments, set_link_parameters


def new_run_directory(results_dir: str | Path, stage: str) -> Path:
    """
    Create a fresh folder for one stage run: ``<results_dir>/<stage>-<UTC time>``.

    :param results_dir: Parent folder (created if missing).
    :param stage: Stage name, e.g. ``gravity``.
    :return: The new folder.
    """
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime('%Y%m%dT%H%M%S')
    base = Path(results_dir).expanduser() / f'{stage}-{stamp}'
    path, k = base, 1
    while True:
        try:
            path.mkdir(parents=True)
            return path
        except FileExistsError:
            k += 1
            path = base.with_name(f'{base.name}-{k}')


def _clean(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return _clean(value.item())
    if isinstance(value, np.ndarray):
        return [_clean(v) for v in value.tolist()]
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def to_json(record: Mapping) -> str:
    """
    Serialise a record on one line (NaN and inf become null).

    :param record: The record.
    :return: One line of JSON, without the newline.
    """
    return json.dumps(_clean(record), separators=(',', ':'), allow_nan=False)


def append_jsonl(path: str | Path, record: Mapping) -> None:
    """
    Append one record as one line, flushed and synced to disk.

    :param path: The log file.
    :param record: The record.
    """
    line = to_json(record) + '\n'
    with open(path, 'a', encoding='utf-8') as handle:
        handle.write(line)
        handle.flush()
        os.fsync(handle.fileno())


def read_jsonl(path: str | Path) -> List[dict]:
    """
    Read a log, skipping a torn last line (a crash mid-write).

    :param path: The log file.
    :return: The records that are whole.
    """
    records = []
    with open(path, encoding='utf-8') as handle:
        for line in handle:
            if not line.endswith('\n'):
                break
            records.append(json.loads(line))
    return records


def write_atomic(path: str | Path, text: str) -> None:
    """
    Write a file by writing a temporary file beside it and renaming it.

    :param path: The file.
    :param text: Its new content.
    """
    path = Path(path)
    handle = tempfile.NamedTemporaryFile('w', dir=path.parent, prefix=f'.{path.name}.',
                                         delete=False, encoding='utf-8')
    try:
        with handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        # A temporary file is private (0600); the results are readable like the log beside
        # them (reading the umask would change it for every thread of the process).
        os.chmod(handle.name, 0o644)
        os.replace(handle.name, path)
    except BaseException:
        Path(handle.name).unlink(missing_ok=True)
        raise


def write_trace(path: str | Path, t: np.ndarray, q: np.ndarray, dq: np.ndarray,
                names: Sequence[str]) -> None:
    """
    Write one experiment's recorded joint states as CSV, atomically.

    :param path: The file.
    :param t: Sample times [s].
    :param q: Joint positions, one row per sample [rad].
    :param dq: Joint velocities, one row per sample [rad/s].
    :param names: Joint names, for the header.
    """
    header = ','.join(['t'] + [f'q_{n}' for n in names] + [f'dq_{n}' for n in names])
    rows = np.column_stack([t, q, dq])
    lines = [','.join(f'{v:.17g}' for v in row) for row in rows]
    write_atomic(path, '\n'.join([header, *lines]) + '\n')


def identified_parameters(arm: ArmDescription, factors: Factors) -> dict:
    """
    Turn identified factors into the parameter file the controller loads.

    :param arm: The arm (its URDF values are the prior the factors scale).
    :param factors: Identified gravity and inertia factors [-].
    :return: A mapping with ``base_parameters`` (``MZR_k``, ``MXR_k`` [kg.m], ``ZZR_k``
        [kg.m^2], joints numbered from the base), ``factors`` and ``links`` (per joint:
        mass [kg], com [m], inertia about the com [kg.m^2]: ``estimates_file`` format).
    """
    model = ArmModel(arm)
    # As parameters, an inertia factor scales the link's lumped second moment K_k.
    theta = apply_factors(model.model, model.prior, factors)
    set_link_parameters(model.model, theta)
    first, second = lumped_moments(model.model, theta)
    base = {}
    for k in range(arm.dof):
        base[f'MZR_{k + 1}'] = float(first[k][2])
        base[f'MXR_{k + 1}'] = float(first[k][0])
        base[f'ZZR_{k + 1}'] = float(second[k][1, 1])
    return {'arm': arm.name,
            'base_parameters': base,
            'factors': {'gravity': factors.gravity.tolist(),
                        'inertia': factors.inertia.tolist()},
            'links': links_of(arm, theta)}


def links_of(arm: ArmDescription, theta: np.ndarray) -> dict:
    """
    Write link parameters the way ``estimates_file`` reads them.

    :param arm: The arm (for the joint names).
    :param theta: Model parameters: 10 per link ([kg], [kg.m], [kg.m^2] about the joint)
        first (the armatures after them are the ``joints`` section's).
    :return: Per joint: ``mass`` [kg], ``com`` [m], ``inertia`` about the centre of mass
        (``[ixx, ixy, ixz, iyy, iyz, izz]``) [kg.m^2].
    """
    links = {}
    for j, name in enumerate(arm.joint_names):
        inertia = pin.Inertia.FromDynamicParameters(np.asarray(theta)[10 * j:10 * (j + 1)])
        tensor = inertia.inertia
        links[name] = {
            'mass': float(inertia.mass),
            'com': [float(v) for v in inertia.lever],
            'inertia': [float(tensor[0, 0]), float(tensor[0, 1]), float(tensor[0, 2]),
                        float(tensor[1, 1]), float(tensor[1, 2]), float(tensor[2, 2])]}
    return links


def write_identified(path: str | Path, parameters: Mapping, header: str = '') -> None:
    """
    Write ``identified.yaml`` atomically.

    :param path: The file.
    :param parameters: From :func:`identified_parameters` (plus any report keys).
    :param header: Comment lines to put on top (without ``#``).
    """
    comment = ''.join(f'# {line}\n' for line in header.splitlines())
    write_atomic(path, comment + yaml.safe_dump(_clean(parameters), sort_keys=False))
