"""
identify_offline: fit a run's records again, or a bag recorded elsewhere, and write the result.

Usage::

    identify_offline RESULTS_FOLDER [--out DIR] [--ros-args -p NAME:=VALUE ...]
    identify_offline BAG --arm ARM_FILE --experiments EXPERIMENTS.yaml [--out DIR]

A run's folder holds its records (``records/``, a rosbag2 bag), its identifier parameters
(``parameters.yaml``) and ``run.yaml``; the refit takes them all, so the same records give the
same ``identified.yaml``. Parameters given after ``--ros-args`` (``-p``, ``--params-file``)
change the fit's settings. A bag recorded elsewhere needs the arm file and the experiments:
a YAML list of the identifier's log entries (``label``, ``q0``, ``start``, ``kp``,
``duration``, and ``kv`` or ``coulomb_compensation`` if the law had them), each with its
``release`` and ``end`` stamps [s]; or a mapping ``{arm: ..., experiments: [...]}``, which
may sit in the bag's folder or beside it as ``experiments.yaml`` (``<bag>.experiments.yaml``).

The result goes to a new folder (``--out``, or ``offline-<UTC time>`` in ``results_dir``),
never into the input; nothing is written if the refit fails.
"""

import argparse
import dataclasses
from pathlib import Path
import sys
from typing import List, Optional, Sequence, Tuple

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.node import Node
import rclpy.utilities
import yaml

from . import identifier_parameters
from .core import find_config, load_arm, NatoscError
from .core.identification.refit import refit
from .core.identification.report import summary_table
from .core.identification.stage import summary_line
from .core.identification.timing import sample_interval
from .core.results.bag import read_records, STATES_TOPIC
from .core.results.files import new_run_directory
from .core.results.run_records import BAG, file_digest, PARAMETERS, read_run, RunInfo
from .core.stages import StageFailed
from .identified_files import write_pose_results
from .node_tools import RCLError, torque_interface

#: The experiments of a bag recorded elsewhere, in the bag's folder or beside it.
EXPERIMENTS = 'experiments.yaml'


def parse(argv: Sequence[str]) -> argparse.Namespace:
    """
    Read the command line (without the ROS arguments).

    :param argv: The arguments after the program's name.
    :return: The options.
    """
    parser = argparse.ArgumentParser(
        prog='identify_offline',
        description='Fit the records of a natosc_ros run again, or a rosbag2 bag recorded '
                    'elsewhere, and write identified.yaml to a new folder.')
    parser.add_argument('input', help='a results folder of the identifier, or a rosbag2 bag')
    parser.add_argument('--out', help='the new results folder (default: offline-<UTC time> '
                        'in results_dir)')
    parser.add_argument('--arm', help="the arm file (default: the run's); a bag recorded "
                        'elsewhere needs it')
    parser.add_argument('--experiments', help='YAML list of the experiments of a bag recorded '
                        'elsewhere, each with its release and end stamps [s] (default: '
                        f'{EXPERIMENTS} in or beside the bag)')
    parser.add_argument('--states-topic', default=STATES_TOPIC,
                        help=f'the joint states topic of the bag (default {STATES_TOPIC})')
    return parser.parse_args(list(argv))


@dataclasses.dataclass(frozen=True)
class Inputs:
    """What a refit reads: the bag, the run (or None for a foreign bag), the experiments."""

    bag: Path
    run: Optional[RunInfo]
    parameters: Optional[Path]
    experiments: Optional[list]
    arm_file: Path


def _read_experiments(path: Path) -> Tuple[list, Optional[str]]:
    try:
        data = yaml.safe_load(Path(path).read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as err:
        raise NatoscError(f'{path}: cannot read the experiments: {err}') from None
    entries, arm = data, None
    if isinstance(data, dict):
        entries, arm = data.get('experiments'), data.get('arm')
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise NatoscError(f'{path}: the experiments must be a list of mappings, each with '
                          'label, q0, start, kp, duration, release and end')
    if arm is not None:
        # A relative path is relative to the file that names it, if it is there.
        here = Path(path).parent / str(arm)
        arm = str(here) if here.exists() else str(arm)
    return entries, arm


def _beside(bag: Path) -> Optional[Path]:
    for candidate in (bag / EXPERIMENTS, bag.parent / f'{bag.name}.{EXPERIMENTS}'):
        if candidate.is_file():
            return candidate
    return None


def inputs_of(options: argparse.Namespace) -> Inputs:
    """
    Find the bag, the run and the arm file an invocation names.

    :param options: The options (:func:`parse`).
    :return: The inputs.
    :raises NatoscError: If the input is neither a run folder with records nor a bag, or a
        bag recorded elsewhere comes without its arm file or experiments.
    """
    source = Path(options.input).expanduser()
    experiments, named_arm = None, None
    if options.experiments:
        experiments, named_arm = _read_experiments(Path(options.experiments))
    if (source / BAG / 'metadata.yaml').is_file():
        run = read_run(source)
        if run.strategy != 'poses':
            raise NatoscError(f'{source} is a run of the {run.strategy} strategy; '
                              "identify_offline refits the pose strategy's records")
        arm_file = Path(options.arm) if options.arm else Path(run.arm_file)
        return Inputs(source / BAG, run, source / PARAMETERS, experiments, arm_file)
    if (source / 'metadata.yaml').is_file():
        beside = _beside(source) if experiments is None else None
        if beside is not None:
            experiments, named_arm = _read_experiments(beside)
        arm = options.arm or named_arm
        if not arm:
            raise NatoscError(f'{source} is a bag without a run: give its arm file (--arm, or '
                              f'arm: in its {EXPERIMENTS})')
        return Inputs(source, None, None, experiments, Path(arm))
    raise NatoscError(f'{source} is neither a results folder with records ({BAG}/) nor a '
                      'rosbag2 bag (metadata.yaml)')


def output_folder(out: Optional[str], results_dir: str, source: Path) -> Path:
    """
    Make the folder a refit writes to.

    :param out: The folder asked for, or None.
    :param results_dir: Where a folder of its own goes otherwise.
    :param source: The input, which is never written into.
    :return: The folder, empty.
    :raises NatoscError: If it is the input or inside it, or exists with files in it.
    """
    if out is None:
        return new_run_directory(results_dir, 'offline')
    path = Path(out).expanduser().resolve()
    inside = source.expanduser().resolve()
    if path == inside or inside in path.parents:
        raise NatoscError(f'--out {out} is in the input {source}: a refit never writes there')
    if path.exists() and any(path.iterdir()):
        raise NatoscError(f'--out {out} exists and is not empty')
    path.mkdir(parents=True, exist_ok=True)
    return path


def _ros_arguments(argv: Sequence[str], inputs: Inputs) -> List[str]:
    """Give the run's parameters first, the arm, then the user's ROS arguments, which win."""
    head = ['identify_offline', '--ros-args']
    if inputs.parameters is not None and inputs.parameters.is_file():
        head += ['--params-file', str(inputs.parameters)]
    head += ['-p', f'arm:={inputs.arm_file}']
    own = list(argv)
    if '--ros-args' in own:
        return head + own[own.index('--ros-args') + 1:]
    return head


def identify(argv: Sequence[str], say=print) -> Path:
    """
    Refit, write the result, and say it.

    :param argv: The whole command line, the program's name first.
    :param say: Where the summary goes.
    :return: The new results folder.
    :raises NatoscError: With the reason, if anything is wrong; nothing is written then.
    """
    options = parse(rclpy.utilities.remove_ros_args(list(argv))[1:])
    inputs = inputs_of(options)
    try:
        rclpy.init(args=_ros_arguments(argv, inputs))
    except RCLError as err:
        raise NatoscError(f'the parameters do not parse: {str(err).split(", at ")[0]}') \
            from None
    try:
        # The identifier's own declarations: the same defaults, ranges and settings.
        node = Node('identifier', start_parameter_services=False, enable_rosout=False)
        try:
            identifier_parameters.declare(node)
            identifier_parameters.validate(node)
            settings = identifier_parameters.pose_settings(node)
            results_dir = node.get_parameter('results_dir').value
            # What the arm added to its commands: the run's, from its parameters file.
            interface = torque_interface(
                node, load_arm(find_config(str(inputs.arm_file))))
        except ParameterException as err:
            raise NatoscError(str(err)) from None
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
    arm_path = find_config(str(inputs.arm_file))
    file_arm = load_arm(arm_path)
    run = inputs.run
    if run is not None:
        if tuple(file_arm.joint_names) != tuple(run.joint_names):
            raise NatoscError(f'the records are of arm {run.arm!r} with joints '
                              f'{list(run.joint_names)}; {inputs.arm_file} has '
                              f'{list(file_arm.joint_names)}')
        if file_digest(arm_path) != run.arm_sha256:
            say(f'note: {inputs.arm_file} is not the arm file the run had: the prior differs')
    records = read_records(inputs.bag, file_arm.joint_names, inputs.experiments,
                           states_topic=options.states_topic)
    # The interface period the run planned for; a foreign bag's is its states' own.
    arm = dataclasses.replace(file_arm, time_step=run.time_step if run is not None
                              else sample_interval(records))
    identification = refit(arm, dataclasses.replace(settings, interface=interface), records,
                           run.rank if run is not None else 0,
                           run.condition if run is not None else float('nan'))
    try:
        line = summary_line(identification)
    except StageFailed as err:
        raise NatoscError(str(err)) from None
    folder = output_folder(options.out, results_dir, Path(options.input))
    write_pose_results(folder, file_arm, identification,
                       [line, f'refit offline of {Path(options.input).resolve()}'])
    say(summary_table(identification))
    say(f'{line}; results in {folder}')
    return folder


def main(args=None) -> int:
    """
    Run identify_offline.

    :param args: The command line (default: ``sys.argv``).
    :return: 0, or 1 with the reason on stderr.
    """
    argv = list(sys.argv if args is None else args)
    try:
        identify(argv)
    except NatoscError as err:
        print(f'identify_offline: {err}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
