"""
The identified parameters of a run, as the files the controller and the user read.

``identified.yaml`` holds the base parameters, which of them the experiments determined and
which come from the prior, and the ``links`` the controller loads with
``-p estimates_file:=<it>``; the pose strategy also writes ``identified.urdf``, the arm's URDF
with the same inertials. Each writer is one strategy's; all write atomically.
"""

from pathlib import Path
from typing import Sequence

from .core import ArmDescription
from .core.base import link_scales, nearest_parameters, planar_link_values
from .core.identification.report import report_dict
from .core.identification.strategy import Identification
from .core.identification.urdf_export import identified_urdf
from .core.model import Factors
from .core.model_strategy import ModelIdentification
from .core.results import identified_parameters, links_of, write_atomic, write_identified


def write_pose_results(folder: Path, arm: ArmDescription, identification: Identification,
                       summary: Sequence[str]) -> Path:
    """
    Write the pose strategy's ``identified.yaml`` (with its report) and ``identified.urdf``.

    :param folder: The run's folder.
    :param arm: The arm (the prior).
    :param identification: The pose strategy's result.
    :param summary: The run's summary lines.
    :return: The path of ``identified.yaml``.
    """
    path = folder / 'identified.yaml'
    parameters = {'arm': arm.name, 'strategy': 'poses', **report_dict(arm, identification),
                  'links': links_of(arm, identification.theta)}
    write_identified(path, parameters, header=(
        f'natosc_ros identifier, arm {arm.name}, strategy poses\n' + '\n'.join(summary)
        + '\nController: -p estimates_file:=<this file>; identified.urdf beside it has the '
        'same inertials'))
    write_atomic(folder / 'identified.urdf', identified_urdf(arm, identification.theta))
    return path


def write_paper_results(folder: Path, arm: ArmDescription, factors: Factors,
                        summary: Sequence[str]) -> Path:
    """
    Write the paper strategy's ``identified.yaml``: the common factors applied to the prior.

    :param folder: The run's folder.
    :param arm: The arm (the prior).
    :param factors: The identified gravity and inertia factors [-].
    :param summary: The run's summary lines.
    :return: The path of ``identified.yaml``.
    """
    path = folder / 'identified.yaml'
    write_identified(path, identified_parameters(arm, factors), header=(
        f'natosc_ros identifier, arm {arm.name}, strategy paper\n' + '\n'.join(summary)
        + '\nController: -p estimates_file:=<this file>'))
    return path


def write_model_results(folder: Path, arm: ArmDescription, strategy: ModelIdentification,
                        summary: Sequence[str]) -> Path:
    """
    Write the model strategy's ``identified.yaml``.

    :param folder: The run's folder.
    :param arm: The arm (the prior).
    :param strategy: The model strategy after its stages.
    :param summary: The run's summary lines.
    :return: The path of ``identified.yaml``.
    """
    path = folder / 'identified.yaml'
    base = strategy.base
    values = strategy.base.of(strategy.theta)
    # The controller gets the full link set nearest to the prior that has these base
    # parameters; the report says which ones the experiments fixed.
    theta = nearest_parameters(base, values, strategy.prior,
                               link_scales(strategy.controller.model))
    solved = sorted((n for n in set().union(*strategy.solved.values()) if n in base.names),
                    key=base.names.index)
    parameters = {
        'arm': arm.name, 'strategy': 'model',
        'base_parameters': base.as_dict(values),
        'identified': solved,
        'from_prior': [n for n in base.names if n not in solved],
        'viscous_friction': {arm.joint_names[k]: float(b)
                             for k, b in enumerate(strategy.friction)},
        'factors': {'gravity': strategy.gravity_factors().tolist(),
                    'inertia': [1.0] * arm.dof},
        'links': links_of(arm, theta),
        'if_uniform_bars': {
            'assumption': 'known link lengths, uniform slender bars (centre of mass in the '
                          'middle): the masses follow from MZR',
            'links': planar_link_values(arm, base.as_dict(values))}}
    write_identified(path, parameters, header=(
        f'natosc_ros identifier, arm {arm.name}, strategy model\n' + '\n'.join(summary)
        + '\nController: -p estimates_file:=<this file>'))
    return path
