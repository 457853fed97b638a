"""Exceptions of the natosc_ros core; nodes catch NatoscError at the ROS boundary."""


class NatoscError(Exception):
    """Base class of every error the core raises on purpose."""


class ArmFileError(NatoscError, ValueError):
    """An arm description file is missing, malformed or physically impossible."""

    def __init__(self, source: str, key: str, problem: str):
        """
        Build the error from where it is and what is wrong.

        :param source: The file (or description) the error is in.
        :param key: The key path inside the file, e.g. ``links[1].mass``; empty for the file.
        :param problem: What is wrong, in words a user can act on.
        """
        self.source = source
        self.key = key
        self.problem = problem
        where = f'{source}: {key}: ' if key else f'{source}: '
        super().__init__(where + problem)


class CommandError(NatoscError, ValueError):
    """An effort or position vector has the wrong length or non-finite entries."""
