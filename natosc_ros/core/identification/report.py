"""
The identifiability report: per base parameter, what the experiments said about it.

Each base parameter gets its prior value, the estimate, the estimate's standard deviation from
the fit, and whether the records determined it (the fit shrank its standard deviation well
below the prior's) or it is the prior's: an undetermined one is reported as such, with the
prior's value, never as identified.
"""

from dataclasses import dataclass
import math
from typing import Dict, List, Mapping, Optional, Tuple

import numpy as np

from .metrics import PoseErrors
from .strategy import Identification
from ..dynamics.arm import ArmDescription
from ..dynamics.model import armature_of


@dataclass(frozen=True)
class ParameterRow:
    """
    One base parameter in the report.

    :ivar name: Its name (``MZR_3``, ``XX_7``, ...).
    :ivar unit: ``kg``, ``kg.m`` or ``kg.m^2``.
    :ivar prior: The prior's value.
    :ivar estimate: The identified value (the prior's, if undetermined).
    :ivar std: Standard deviation of the estimate from the fit.
    :ivar determined: The records determined it.
    :ivar gravity: It acts in the gravity torque.
    """

    name: str
    unit: str
    prior: float
    estimate: float
    std: float
    determined: bool
    gravity: bool

    @property
    def relative_std(self) -> float:
        """
        Give the standard deviation relative to the estimate.

        :return: ``std / |estimate|`` [-] (inf for an estimate of 0).
        """
        return self.std / abs(self.estimate) if self.estimate else math.inf


def report_rows(identification: Identification) -> Tuple[ParameterRow, ...]:
    """
    Build the report's rows.

    :param identification: The pose strategy's result.
    :return: One row per base parameter, in the base set's order.
    """
    base, fit = identification.base, identification.fit
    rows = []
    for i, name in enumerate(base.names):
        determined = bool(fit.determined[i])
        rows.append(ParameterRow(
            name=name, unit=base.units[i], prior=float(identification.prior[i]),
            estimate=float(fit.theta_b[i] if determined else identification.prior[i]),
            std=float(fit.std[i]), determined=determined, gravity=bool(base.gravity[i])))
    return tuple(rows)


def report_dict(arm: ArmDescription, identification: Identification,
                truth: Optional[np.ndarray] = None) -> Dict[str, object]:
    """
    Give the report as ``identified.yaml`` keeps it.

    :param arm: The arm (joint names).
    :param identification: The pose strategy's result.
    :param truth: The true base parameters, where known (a simulated arm's benchmark).
    :return: ``base_parameters`` (name to value), ``identified`` and ``from_prior`` (names),
        ``report`` (per name: prior, estimate, std, unit, determined, gravity), ``joints``
        (:func:`joints_dict`), the loop's delay [steps], the fit's residual [rad], the
        plan's rank and condition number, and ``validation`` (records the fit never saw,
        predicted by the identified model and the prior) if there were any.
    """
    rows = report_rows(identification)
    fit, plan = identification.fit, identification.plan
    report = {}
    for k, row in enumerate(rows):
        entry = {'prior': row.prior, 'estimate': row.estimate, 'std': row.std,
                 'unit': row.unit, 'determined': row.determined, 'gravity': row.gravity}
        if truth is not None:
            entry['true'] = float(truth[k])
        report[row.name] = entry
    return {
        'base_parameters': {row.name: row.estimate for row in rows},
        'identified': [row.name for row in rows if row.determined],
        'from_prior': [row.name for row in rows if not row.determined],
        'report': report,
        'joints': joints_dict(arm, identification),
        'fit': {'rms_rad': fit.rms, 'iterations': fit.iterations, 'samples': fit.samples,
                'delay_steps': fit.delay, 'correlation_samples': fit.correlation,
                'experiments': len(identification.records),
                'simulated_seconds': identification.simulated_seconds},
        'plan': {'rank': plan.rank, 'unknowns': int(len(fit.std)),
                 'condition_number': plan.condition},
        'consistency': {'status': identification.consistency.status,
                        'message': identification.consistency.message,
                        'base_residual': identification.consistency.base_residual},
        **({'validation': identification.validation.to_dict()}
           if identification.validation is not None else {}),
        'command_interface': interface_dict(identification),
    }


def interface_dict(identification: Identification) -> Dict[str, object]:
    """
    Say what the arm added to every command, and so what the parameters are.

    :param identification: The pose strategy's result.
    :return: ``kind``, ``vendor_model`` (the file, or empty), ``identified`` (what the
        parameters are) and ``efforts`` (how the arm's efforts read, or empty); where the
        robot's model was not given, ``vendor_estimate``: its gravity as the measured torques
        told it (``parameters``, 11 per joint, of which the masses and first moments act;
        ``offset`` [N.m]; ``misfit_rms`` [N.m]), which the controller sends its torque less
        of once it loads this file.
    """
    interface = identification.interface
    if interface is None or not interface.compensates:
        return {'kind': 'full', 'vendor_model': '', 'efforts': '',
                'identified': "the arm's own parameters: the command is the joint torque"}
    estimate = identification.vendor
    if not interface.known and estimate is not None:
        return {'kind': interface.kind, 'vendor_model': '', 'efforts': 'measured',
                'identified': ("the arm's own parameters: the robot adds its own gravity "
                               'model, not given, which the measured torques told '
                               '(vendor_estimate) and the fit added back'),
                'vendor_estimate': {'parameters': [float(v) for v in estimate.parameters],
                                    'offset': [float(v) for v in estimate.offset],
                                    'misfit_rms': estimate.rms, 'delay_steps': estimate.delay}}
    return {'kind': interface.kind, 'vendor_model': str(interface.vendor.source),
            'efforts': identification.effort_reading or '',
            'identified': ("the arm's own parameters: the robot adds the vendor model's "
                           'gravity to every command, which the law sent its torque less '
                           'and the fit added back')}


def joints_dict(arm: ArmDescription, identification: Identification) -> Dict[str, dict]:
    """
    Give each joint's drive terms as ``identified.yaml``'s ``joints`` section keeps them.

    :param arm: The arm (joint names).
    :param identification: The pose strategy's result.
    :return: Per joint name: ``armature`` [kg.m^2] and where it comes from
        (``armature_source``: ``identified``, ``prior (undetermined)``, ``merged into`` the
        base parameters it acts in, or ``arm file`` when armatures are not identified) with
        ``armature_std`` where identified; ``viscous`` [N.m.s/rad] and ``coulomb`` [N.m]
        friction, and the torque ``offset`` [N.m] the drive adds to every command where
        identified, with their standard deviations.
    """
    base, fit = identification.base, identification.fit
    nb, n = len(base.names), len(arm.joint_names)
    armature = armature_of(identification.theta)
    merged = dict(base.merged)
    joints = {}
    for j, name in enumerate(arm.joint_names):
        entry = {'armature': float(armature[j])}
        label = f'IA_{j + 1}'
        if label in base.names:
            b = base.names.index(label)
            entry['armature_std'] = float(fit.std[b])
            entry['armature_source'] = ('identified' if fit.determined[b]
                                        else 'prior (undetermined)')
        elif j in merged:
            entry['armature_source'] = f'merged into {", ".join(merged[j])}'
        else:
            entry['armature_source'] = 'arm file'
        entry.update(viscous=float(fit.friction[j]), viscous_std=float(fit.std[nb + j]),
                     coulomb=float(fit.coulomb[j]), coulomb_std=float(fit.std[nb + n + j]))
        if fit.offset is not None:
            entry.update(offset=float(fit.offset[j]),
                         offset_std=float(fit.std[nb + 2 * n + j]))
        joints[name] = entry
    return joints


def summary_table(identification: Identification,
                  truth: Optional[Mapping[str, float]] = None) -> str:
    """
    Format the report as a text table for people.

    :param identification: The pose strategy's result.
    :param truth: True base parameters by name, where known.
    :return: One line per base parameter (name, unit, prior, estimate, std, source), and a
        closing line with the counts.
    """
    rows = report_rows(identification)
    header = f'{"parameter":<10} {"unit":<7} {"prior":>12} {"estimate":>12} {"std":>9}'
    if truth is not None:
        header += f' {"true":>12} {"error":>9}'
    lines: List[str] = [header + '  source']
    for row in rows:
        line = (f'{row.name:<10} {row.unit:<7} {_number(row.prior):>12} '
                f'{_number(row.estimate):>12} {row.std:>9.2g}')
        if truth is not None:
            value = truth.get(row.name, math.nan)
            line += f' {_number(value):>12} {abs(row.estimate - value):>9.2g}'
        lines.append(line + ('  identified' if row.determined else '  prior (undetermined)'))
    determined = [row for row in rows if row.determined]
    worst = max((row.relative_std for row in determined if row.estimate), default=math.nan)
    lines.append(f'{len(determined)} of {len(rows)} base parameters determined, worst '
                 f'relative std {worst:.2g}; fit {identification.fit.rms:.2g} rad rms over '
                 f'{len(identification.records)} experiments, '
                 f'{identification.simulated_seconds:.1f} s')
    if identification.validation is not None:
        lines.append(identification.validation.summary())
    return '\n'.join(lines)


def errors_line(label: str, errors: PoseErrors) -> str:
    """
    Format pose-based errors for the summary.

    :param label: ``prior`` or ``estimate``.
    :param errors: The errors.
    :return: One line: gravity-torque and mass-matrix errors, RMS and worst [-].
    """
    return (f'{label:<9} gravity torque {errors.gravity:.2e} rms ({errors.gravity_worst:.2e} '
            f'worst), mass matrix {errors.mass_matrix:.2e} rms '
            f'({errors.mass_matrix_worst:.2e} worst) over {errors.poses} poses')


def _number(value: float) -> str:
    # Adding 0.0 turns -0.0 into 0.0: a zero is printed as a zero.
    return f'{value + 0.0:.6g}'
