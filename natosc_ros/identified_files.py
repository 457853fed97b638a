"""
The identified parameters of a run, as the files the controller and the user read.

``identified.yaml`` holds the base parameters, which of them the experiments determined and
which come from the prior, and the ``links`` the controller loads with
``-p estimates_file:=<it>``; the pose strategy also writes ``identified.urdf``, the arm's URDF
with the same inertials, and for a planar arm the masses its links have if they are uniform
bars. Each writer is one strategy's; all write atomically.
"""

import math
from pathlib import Path
from typing import Mapping, Optional, Sequence, Tuple

import yaml

from .core import ArmDescription
from .core.dynamics.base import planar_link_values
from .core.dynamics.model import Factors
from .core.identification.report import report_dict
from .core.identification.strategy import Identification
from .core.identification.urdf_export import identified_urdf
from .core.results.files import identified_parameters, links_of, write_atomic, write_identified
from .core.results.plots import plot_fit, plot_parameters, plot_sweep, plot_validation
from .core.stages import FittedRecord, ParameterValues

#: Relative gap between the identified ZZR and a uniform bar's that contradicts the bars [-].
BAR_TOLERANCE = 0.05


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
    if arm.is_planar:
        # Joint data fix only the base parameters; with the lengths known and each link a
        # uniform bar, they also give the masses, which the user may want.
        parameters['if_uniform_bars'] = uniform_bars(arm, parameters['base_parameters'])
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


def uniform_bars(arm: ArmDescription, values: Mapping[str, float]) -> dict:
    """
    Give the masses uniform bars would have, and say where the identified ZZR refutes them.

    :param arm: The planar arm (its lengths are taken as known).
    :param values: Base parameters by name ([kg.m], [kg.m^2]).
    :return: ``assumption``, ``links`` (per joint: mass [kg], ``zzr_if_bar``,
        ``zzr_identified`` [kg.m^2]) and ``contradicted``: the joints whose identified ZZR
        is more than :data:`BAR_TOLERANCE` off a bar's.
    """
    links = planar_link_values(arm, values)
    contradicted = [name for name, link in links.items()
                    if link['zzr_identified'] is not None and not math.isclose(
                        link['zzr_identified'], link['zzr_if_bar'], rel_tol=BAR_TOLERANCE)]
    return {'assumption': 'known link lengths, uniform slender bars (centre of mass in the '
                          'middle): the masses follow from MZR',
            'links': links, 'contradicted': contradicted}


def uniform_bars_warning(path: Path) -> Optional[str]:
    """
    Say whether an ``identified.yaml``'s uniform-bar masses are refuted by its own ZZR.

    :param path: The file.
    :return: The warning, or None (no such section, or the bars hold).
    """
    bars = (yaml.safe_load(Path(path).read_text()) or {}).get('if_uniform_bars') or {}
    joints = bars.get('contradicted') or []
    if not joints:
        return None
    gaps = ', '.join(
        f'{j}: ZZR {bars["links"][j]["zzr_identified"]:.4g} identified, '
        f'{bars["links"][j]["zzr_if_bar"]:.4g} for a bar' for j in joints)
    return (f'if_uniform_bars in {Path(path).name}: the masses there assume uniform bars, '
            f'which the identified ZZR contradicts ({gaps}): do not use those masses; the '
            'base parameters and links do not depend on them')


def write_plots(folder: Path, arm_name: str, joint_names: Tuple[str, ...], stage: str,
                sweep: Sequence[Mapping], fitted: Sequence[Tuple[int, FittedRecord]],
                parameters: Optional[ParameterValues], true: Optional[Sequence[float]] = None,
                caption: str = '', validation: Sequence[Tuple[int, str, tuple]] = ()) -> None:
    """
    Write a stage's plots into ``<folder>/plots`` (a function a worker process can run).

    :param folder: The run's folder.
    :param arm_name: For the titles.
    :param joint_names: The arm's joints.
    :param stage: The stage's name.
    :param sweep: The log entries of a paper search (periods against the factor), or none.
    :param fitted: (experiment number, record with its fitted replay) per fitted record.
    :param parameters: The base parameters the stage ended with, or None.
    :param true: The true base parameters, where known (a simulation's script).
    :param caption: The parameter plot's caption; default: after which stage.
    :param validation: (experiment number, label, (times [s], measured, identified and prior
        positions [rad])) of the validation records; the first is plotted.
    """
    plots = Path(folder) / 'plots'
    plots.mkdir(exist_ok=True)
    if sweep:
        plot_sweep(plots / f'{stage}_periods.png', sweep, f'{arm_name}: {stage} stage')
    for number, record in fitted:
        plot_fit(plots / f'experiment_{number:03d}_fit.png', record.t, record.q,
                 record.fitted_t, record.fitted_q, joint_names,
                 f'{arm_name}, experiment {number} ({record.label}): measured and fitted')
    for number, label, (t, q, identified, prior) in validation[:1]:
        plot_validation(plots / f'experiment_{number:03d}_validation.png', t, q, identified,
                        prior, joint_names, f'{arm_name}, experiment {number} ({label}): '
                        'not fitted; predicted by the identified model and the prior')
    if parameters is not None:
        plot_parameters(plots / 'parameters.png', parameters.names, parameters.units,
                        parameters.prior, parameters.identified,
                        f'{arm_name}: base parameters, {caption or f"after the {stage} stage"}',
                        std=parameters.std, true=true, from_prior=parameters.from_prior)
