"""
The plots of a run: records with the fit, a validation record, the parameters.

Each record is drawn with the fitted model over it, a validation record with the identified
model's and the prior's predictions over it.

Every plot is drawn on a :class:`matplotlib.figure.Figure` without pyplot (no GUI backend, no
global state, safe in a node), with its legend outside the axes so that it covers no data,
and is written to a temporary file and renamed. A plot with nothing to show is not written.
"""

import os
from pathlib import Path
from typing import Mapping, Optional, Sequence, TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def _plot_joints(path: str | Path, t0: float, q_lines: Sequence[tuple], names: Sequence[str],
                 title: str) -> None:
    """Draw one panel per joint, each line (times, positions, style) from ``t0``, and save."""
    n = len(names)
    figure = _figure(figsize=(6.4, 1.0 + 1.2 * n), layout='constrained')
    axes = np.atleast_1d(figure.subplots(n, 1, sharex=True))
    for j, (ax, name) in enumerate(zip(axes, names)):
        for t, q, style in q_lines:
            ax.plot(t - t0, q[:, j], **style)
        ax.set_ylabel(f'{name}\n[rad]', fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel('t since the release [s]')
    handles, labels = axes[0].get_legend_handles_labels()
    figure.legend(handles, labels, loc='outside lower center', ncols=len(q_lines), fontsize=8)
    figure.suptitle(title, fontsize=9, x=0.02, ha='left')
    _save(figure, path)


def plot_fit(path: str | Path, t: np.ndarray, q: np.ndarray, fitted_t: np.ndarray,
             fitted_q: np.ndarray, names: Sequence[str], title: str) -> bool:
    """
    Plot one experiment's measured joint positions with the fitted model's over them.

    :param path: PNG file to write.
    :param t: Sample times [s].
    :param q: Measured positions, one row per sample [rad].
    :param fitted_t: Times of the fitted trajectory [s]; NaN rows separate its pieces.
    :param fitted_q: The fitted model's positions, one row per time [rad].
    :param names: Joint names.
    :param title: Plot title.
    :return: Whether a plot was written (not for an empty record).
    """
    if len(t) < 2:
        return False
    # Relative to the first sample: the swing, not the pose, is what the fit reproduces.
    _plot_joints(path, t[0], [
        (t, np.atleast_2d(q), {'color': 'C0', 'lw': 1.6, 'label': 'measured'}),
        (fitted_t, np.atleast_2d(fitted_q),
         {'color': 'C1', 'lw': 1.0, 'ls': '--', 'label': 'fitted model'})], names, title)
    return True


def plot_validation(path: str | Path, t: np.ndarray, q: np.ndarray, identified: np.ndarray,
                    prior: np.ndarray, names: Sequence[str], title: str) -> bool:
    """
    Plot a validation record with the identified model's and the prior's replays over it.

    :param path: PNG file to write.
    :param t: Sample times [s].
    :param q: Measured positions, one row per sample [rad].
    :param identified: The identified model's replay from the first sample, at the samples
        [rad].
    :param prior: The prior's replay, likewise [rad].
    :param names: Joint names.
    :param title: Plot title.
    :return: Whether a plot was written (not for an empty record).
    """
    if len(t) < 2:
        return False
    _plot_joints(path, t[0], [
        (t, np.atleast_2d(q), {'color': 'C0', 'lw': 1.6, 'label': 'measured (not fitted)'}),
        (t, identified, {'color': 'C1', 'lw': 1.0, 'ls': '--', 'label': 'identified model'}),
        (t, prior, {'color': 'C2', 'lw': 1.0, 'ls': ':', 'label': 'prior'})], names, title)
    return True


def plot_parameters(path: str | Path, names: Sequence[str], units: Sequence[str],
                    prior: np.ndarray, identified: np.ndarray, title: str,
                    std: Optional[np.ndarray] = None, true: Optional[np.ndarray] = None,
                    from_prior: Sequence[str] = ()) -> bool:
    """
    Plot each base parameter's prior, identified and (where known) true value.

    Each row is one parameter, its values divided by the largest magnitude among them, so
    that a mass and a product of inertia share one axis; the row's label gives that scale.

    :param path: PNG file to write.
    :param names: Base parameter names.
    :param units: Their units.
    :param prior: The prior's values ([kg], [kg.m], [kg.m^2]).
    :param identified: The identified values.
    :param title: Plot title.
    :param std: The identified values' standard deviations, if known.
    :param true: The true values, if known (a simulation).
    :param from_prior: Parameters the experiments did not determine (kept at the prior).
    :return: Whether a plot was written (not without parameters).
    """
    if not len(names):
        return False
    prior, identified = np.asarray(prior, dtype=float), np.asarray(identified, dtype=float)
    columns = [np.abs(prior), np.abs(identified)]
    if true is not None:
        columns.append(np.abs(np.asarray(true, dtype=float)))
    largest = np.max(columns, axis=0)
    scale = np.where(largest > 1e-12, largest, 1.0)
    rows = np.arange(len(names))[::-1]
    figure = _figure(figsize=(6.4, 1.2 + 0.26 * len(names)), layout='constrained')
    ax = figure.subplots()
    ax.axvline(0.0, color='0.6', lw=0.8)
    ax.plot(prior / scale, rows, 'o', mfc='none', color='C0', label='prior')
    error = None if std is None else np.asarray(std, dtype=float) / scale
    ax.errorbar(identified / scale, rows, xerr=error, fmt='x', color='C1', capsize=2,
                label='identified' + (' (1 std)' if std is not None else ''))
    if true is not None:
        ax.plot(np.asarray(true, dtype=float) / scale, rows, '+', ms=10, color='C2',
                label='true')
    ax.set_yticks(rows, [
        f'{n}{" (prior)" if n in from_prior else ""}: '
        + (f'1 = {s:.3g} {u}' if big > 1e-12 else f'all 0 {u}')
        for n, s, big, u in zip(names, scale, largest, units)], fontsize=7)
    for label, name in zip(ax.get_yticklabels(), names):
        if name in from_prior:
            label.set_color('0.5')
    ax.set_xlabel('value / scale on the row [-]')
    ax.grid(True, axis='x', alpha=0.3)
    figure.legend(loc='outside lower center', ncols=3, fontsize=8)
    figure.suptitle(title, fontsize=9, x=0.02, ha='left')
    _save(figure, path)
    return True


def plot_sweep(path: str | Path, records: Sequence[Mapping], title: str,
               paper: Optional[Mapping] = None) -> bool:
    """
    Plot periods per record against the factor, with the paper's points beside ours.

    :param path: PNG file to write.
    :param records: Experiment records (``factor``, ``periods``, ``periods_crude``, ``fell``).
    :param title: Plot title.
    :param paper: The paper's table (``factor``, ``periods``; None = fell), if any.
    :return: Whether a plot was written (not when no record has a factor).
    """
    records = [r for r in records if r.get('factor') is not None]
    if not records:
        return False
    figure = _figure(figsize=(6.4, 4.0), layout='constrained')
    axes = figure.subplots()
    standing = [r for r in records if not r['fell']]
    axes.plot([r['factor'] for r in standing], [_zero(r['periods']) for r in standing], 'o-',
              label='ours: duration / period')
    axes.plot([r['factor'] for r in standing], [_zero(r['periods_crude']) for r in standing],
              'x', label='ours: crossings / 2 (paper metric)')
    fallen = [r['factor'] for r in records if r['fell']]
    if fallen:
        axes.plot(fallen, [0.0] * len(fallen), 'v', color='red', label='ours: fell')
    if paper:
        points = [(f, p) for f, p in zip(paper['factor'], paper['periods']) if p is not None]
        axes.plot(*zip(*points), 's--', mfc='none', label='paper')
    axes.set_xlabel('factor [-]')
    axes.set_ylabel('periods in the record [-]')
    axes.grid(True, alpha=0.3)
    figure.legend(loc='outside lower center', ncols=2, fontsize=8)
    figure.suptitle(title, fontsize=9, x=0.02, ha='left')
    _save(figure, path)
    return True


def _zero(value):
    return 0.0 if value is None else value


def _figure(**options) -> 'Figure':
    # matplotlib takes half a second to import: only the process that draws pays for it
    # (the identifier's worker, not the node at its start).
    from matplotlib.figure import Figure
    return Figure(**options)


def _save(figure: 'Figure', path) -> None:
    path = Path(path)
    temporary = path.with_name(f'.{path.stem}.tmp{path.suffix}')
    figure.savefig(temporary, dpi=100)
    os.chmod(temporary, 0o644)
    os.replace(temporary, path)
