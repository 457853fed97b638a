"""Find the files the package installs (arm descriptions, parameter files)."""

import os
from pathlib import Path
import sys
from typing import List

PACKAGE = 'natosc_ros'


def share_directories() -> List[Path]:
    """
    List where the package's shared files may be, most specific first.

    The ament index (a colcon build, or a pip install with ``AMENT_PREFIX_PATH`` set), then
    this interpreter's prefix (a plain ``pip install``), then the source tree.

    :return: Existing directories, each holding ``config/``.
    """
    found = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            found.append(Path(prefix) / 'share' / PACKAGE)
    found.append(Path(sys.prefix) / 'share' / PACKAGE)
    found.append(Path(__file__).resolve().parents[2])
    return [path for path in found if (path / 'config').is_dir()]


def find_config(name: str) -> Path:
    """
    Resolve a config file name the way a user means it.

    A path that exists (absolute, or relative to the working directory) is taken as it is;
    otherwise a bare name such as ``arm_2dof.yaml`` (or ``arm_2dof``) is looked up in the
    package's ``config/`` directories.

    :param name: A path or a file name.
    :return: The file; a name found nowhere is returned as given, so the error that follows
        names what the user typed.
    """
    given = Path(name).expanduser()
    if given.exists():
        return given
    candidates = [given.name] if given.suffix else [given.name + '.yaml', given.name]
    for share in share_directories():
        for candidate in candidates:
            path = share / 'config' / candidate
            if path.is_file():
                return path
    return given
