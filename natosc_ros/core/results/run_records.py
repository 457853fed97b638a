"""
What a run keeps so that its records can be fitted again offline.

Beside ``identified.yaml`` a run's folder holds:

- ``records/``: the records as a rosbag2 bag with MCAP storage (:mod:`.bag`);
- ``parameters.yaml``: the identifier's parameters as a ROS 2 parameters file
  (``identifier: ros__parameters: ...``), which both ``identify_offline`` and a new run
  (``--params-file``) read;
- ``run.yaml``: the arm file the prior came from (its path and SHA-256), the joints, the
  interface period the plan was made for, and the plan's rank and condition number.

They are written when the records end, before the fit (a fit that fails or is stopped
leaves them), or when a call fails with records.
"""

from dataclasses import dataclass
import hashlib
from pathlib import Path
from typing import Any, List, Mapping, Optional, Sequence

import numpy as np
import yaml

from .bag import BagRecord, write_records
from .files import write_atomic
from ..exceptions import NatoscError

BAG = 'records'
PARAMETERS = 'parameters.yaml'
RUN = 'run.yaml'


def file_digest(path: str | Path) -> str:
    """
    Give a file's SHA-256, which says whether an arm file changed since a run.

    :param path: The file.
    :return: The hexadecimal digest.
    """
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass(frozen=True)
class RunInfo:
    """
    What a run's ``run.yaml`` says.

    :ivar arm: The arm's name.
    :ivar arm_file: The arm file the prior came from.
    :ivar arm_sha256: Its SHA-256 at the run.
    :ivar joint_names: The arm's joints, in the records' order.
    :ivar strategy: The strategy that ran.
    :ivar time_step: The interface period the plan was made for [s].
    :ivar rank: The plan's rank.
    :ivar condition: The plan's condition number [-].
    """

    arm: str
    arm_file: str
    arm_sha256: str
    joint_names: tuple
    strategy: str
    time_step: float
    rank: int = 0
    condition: float = float('nan')

    def to_dict(self) -> dict:
        """
        Give the mapping ``run.yaml`` holds.

        :return: Plain values.
        """
        return {'arm': self.arm, 'arm_file': self.arm_file, 'arm_sha256': self.arm_sha256,
                'joint_names': list(self.joint_names), 'strategy': self.strategy,
                'time_step': float(self.time_step),
                'plan': {'rank': int(self.rank), 'condition_number': float(self.condition)},
                'records': BAG, 'parameters': PARAMETERS}


class RunRecords:
    """The records of one call, kept until they are written as the run's bag."""

    def __init__(self, folder: Path, joint_names: Sequence[str]):
        """
        Start with no record.

        :param folder: The run's folder.
        :param joint_names: The arm's joints.
        """
        self.folder = Path(folder)
        self.joint_names = tuple(joint_names)
        self.records: List[BagRecord] = []
        self.written = False

    def add(self, entry: Mapping[str, Any], t: np.ndarray, q: np.ndarray, dq: np.ndarray,
            effort: Optional[np.ndarray], command_t: np.ndarray, commands: np.ndarray) -> None:
        """
        Keep one experiment's record.

        :param entry: Its log entry (``release`` and ``end`` are added from the stamps).
        :param t: State stamps [s].
        :param q: Joint positions [rad].
        :param dq: Joint velocities [rad/s].
        :param effort: Joint torques as reported [N.m], or None.
        :param command_t: Stamps of the states the commands answered [s].
        :param commands: The commands [N.m].
        """
        entry = {**entry, 'release': float(t[0]), 'end': float(t[-1])}
        self.records.append(BagRecord(entry, t, q, dq, effort, command_t, commands))

    def write(self, info: RunInfo, parameters: Mapping[str, Any]) -> Optional[Path]:
        """
        Write the bag, ``parameters.yaml`` and ``run.yaml`` (once; nothing without records).

        :param info: What ``run.yaml`` says.
        :param parameters: The identifier's parameter values.
        :return: The bag's folder, or None if nothing was written.
        """
        if self.written or not self.records:
            return None
        self.written = True
        write_atomic(self.folder / PARAMETERS, yaml.safe_dump(
            {'identifier': {'ros__parameters': dict(parameters)}}, sort_keys=True))
        write_atomic(self.folder / RUN, '# natosc_ros: what identify_offline refits the '
                     'records with\n' + yaml.safe_dump(info.to_dict(), sort_keys=False))
        return write_records(self.folder / BAG, self.joint_names, self.records)


def read_run(folder: str | Path) -> RunInfo:
    """
    Read a run folder's ``run.yaml``.

    :param folder: The run's folder.
    :return: What it says.
    :raises NatoscError: If the folder has no ``run.yaml`` or it is malformed.
    """
    path = Path(folder) / RUN
    if not path.is_file():
        raise NatoscError(f'{folder} is not a run folder with records (no {RUN}); a bag '
                          'recorded elsewhere needs --arm and --experiments')
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
        plan = data.get('plan') or {}
        return RunInfo(arm=str(data['arm']), arm_file=str(data['arm_file']),
                       arm_sha256=str(data.get('arm_sha256', '')),
                       joint_names=tuple(str(n) for n in data['joint_names']),
                       strategy=str(data.get('strategy', 'poses')),
                       time_step=float(data['time_step']), rank=int(plan.get('rank', 0)),
                       condition=float(plan.get('condition_number', float('nan'))))
    except (yaml.YAMLError, AttributeError, KeyError, TypeError, ValueError) as err:
        raise NatoscError(f'{path} is malformed: {err}') from None
