#!/usr/bin/env python3
"""
Reproduce the paper's Tables I-VI: the same factors and update counts, our periods beside its.

For each table it starts sim_node, controller and identifier on that table's arm, runs
``/identifier/sweep`` over the table's factors (the gravity tables in gravity mode, the
inertia tables in proportional mode with kp = 1.25 and exact gravity), and writes the
comparison to ``results/reproduction.md`` (and prints it), with a plot per table beside it
(``reproduction_table_<N>.png``: periods against the factor, the paper's points and ours).
All six tables take about
25 minutes (the inertia tables are 11 x 20,000 updates each); ``--tables I,III,V`` runs the
gravity ones only.
"""

import argparse
import json
from pathlib import Path
import sys
import time

from natosc_ros.core.results.files import plot_sweep
from natosc_ros.rig import Rig, RigError
from rclpy.executors import ExternalShutdownException


ROOT = Path(__file__).resolve().parents[1]
NOTE = """\
Ours: "duration / T" is the record's length over the period from interpolated zero
crossings; "crossings / 2" is the paper's crude count. An exact simulation of fm = 1.000
stands still (0 periods) where the paper counts 4.1, and below fm ~ 1.005 its counts are
higher than ours: they fit an extra stiffness of about 1 % of over-compensation, which its
own "falls at 0.999" contradicts (DESIGN.md section 7). The inertia tables' half-period steps
(35.50, 36.00, 36.50, ...) are the crude count's resolution.
"""


def run_table(name, table, results):
    """Run one table's sweep; return (rows, wall seconds)."""
    stage = table['stage']
    updates = table['updates']
    factors = '[' + ', '.join(f'{f:.3f}' for f in table['factor']) + ']'
    arm = f'arm_{table["dof"]}dof.yaml'
    rig = Rig(arm, ['-p', f'sweep_stage:={stage}', '-p', f'sweep_factors:={factors}',
                    '-p', f'{stage}_updates:={updates}', '-p', f'results_dir:={results}',
                    '-p', 'plots:=true'], log_level='warn')
    start = time.monotonic()
    try:
        response = rig.call('/identifier/sweep')
    finally:
        rig.close()
    if not response.success:
        raise RigError(f'Table {name}: {response.message}')
    folder = Path(response.message.rsplit(' in ', 1)[-1])
    records = [json.loads(line) for line in (folder / 'experiments.jsonl').read_text()
               .splitlines() if line]
    return records, time.monotonic() - start, folder


def fmt(value, digits=2):
    return '-' if value is None else f'{value:.{digits}f}'


def main() -> int:
    """Run the reproduction; return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--tables', default='I,II,III,IV,V,VI', help='comma separated')
    parser.add_argument('--output', default=str(ROOT / 'results' / 'reproduction.md'))
    args = parser.parse_args()
    tables = json.loads((ROOT / 'bench' / 'paper_tables.json').read_text())
    results = ROOT / 'results' / 'reproduction'
    parts = ["# The paper's Tables I-VI, reproduced\n", NOTE]
    for name in args.tables.split(','):
        table = tables[name]
        records, wall, folder = run_table(name, table, results)
        plot = Path(args.output).with_name(f'reproduction_table_{name}.png')
        plot_sweep(plot, records, f'Table {name}: {table["dof"]}-DOF {table["stage"]}, '
                   f'{table["updates"]} updates', paper=table)
        parts.append(f'\n## Table {name}: {table["dof"]}-DOF, {table["stage"]} stage, '
                     f'{table["updates"]} updates ({wall:.0f} s wall, {folder.name})\n')
        parts.append('| factor | paper periods | ours: duration / T | ours: crossings / 2 '
                     '| omega [rad/s] |\n|---|---|---|---|---|')
        for record, paper in zip(records, table['periods']):
            if record['fell']:
                ours = ('falls', 'falls', '-')
            else:
                ours = (fmt(record['periods']), fmt(record['periods_crude'], 1),
                        fmt(record['omega'], 4))
            parts.append(f'| {record["factor"]:.3f} | '
                         f'{"falls" if paper is None else fmt(paper)} | ' + ' | '.join(ours)
                         + ' |')
        print('\n'.join(parts[-3 - len(records):]), flush=True)
    text = '\n'.join(parts) + '\n'
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(text)
    print(f'\n{text}\nwritten to {args.output}')
    return 0


if __name__ == '__main__':
    try:
        sys.exit(main())
    except (KeyboardInterrupt, ExternalShutdownException):
        # Ctrl-C: the nodes were stopped by Rig.close(); the results so far are on disk.
        print('interrupted', file=sys.stderr)
        sys.exit(130)
    except RigError as err:
        print(f'not reproduced: {err}', file=sys.stderr)
        sys.exit(1)
