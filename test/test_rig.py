"""A run's nodes keep to a ROS domain of their own: two runs on one machine never meet."""

import contextlib
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Iterator

from natosc_ros.core import NatoscError
from natosc_ros.rig import claim_domain, release_domain
import pytest

ROOT = Path(__file__).resolve().parent.parent
HOLDER = ('import time\n'
          'from natosc_ros.rig import claim_domain\n'
          'print(claim_domain(), flush=True)\n'
          'time.sleep(60)\n')


def test_a_domain_another_run_holds_is_refused_and_a_free_one_is_given():
    """Asking for another process's domain is refused with the reason; any free one works."""
    with _script(HOLDER) as line:
        domain = int(line)
        with pytest.raises(NatoscError, match=f'ROS_DOMAIN_ID {domain} is in use'):
            claim_domain(domain)
        free = claim_domain()
        assert free != domain
        release_domain(free)


@contextlib.contextmanager
def _script(code: str) -> Iterator[str]:
    # A Python process running the code, its first line of output, and its kill at the end.
    process = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True)
    try:
        yield process.stdout.readline()
    finally:
        process.kill()
        process.wait()


@pytest.mark.slow
def test_two_identify_runs_at_once_each_identify_their_own_arm(tmp_path):
    """Two scripts/identify.py runs started together each finish with their own result."""
    params = tmp_path / 'short.yaml'
    params.write_text('identifier:\n  ros__parameters:\n    poses_experiments: 3\n'
                      '    poses_duration: 1.5\n    plots: false\n')
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
    runs = [subprocess.Popen([sys.executable, str(ROOT / 'scripts' / 'identify.py'), '--ideal',
                              '--params', str(params), '--results', str(tmp_path / f'run{k}')],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             env=env, cwd=ROOT)
            for k in range(2)]
    outputs = [run.communicate(timeout=600)[0] for run in runs]
    for k, (run, output) in enumerate(zip(runs, outputs)):
        assert run.returncode == 0, output[-2000:]
        assert '/identifier/identify: ok' in output
        assert str(tmp_path / f'run{k}') in output


ORPHANING = ('import os, time\n'
             'from natosc_ros.core.identification.workers import LoopWorkers\n'
             'from natosc_ros.core.identification.strategy import PoseStrategy\n'
             'from natosc_ros.core import find_config, load_arm\n'
             'if __name__ == "__main__":\n'
             '    loop = PoseStrategy(load_arm(find_config("arm_2dof.yaml"))).loop\n'
             '    workers = LoopWorkers(loop, None, 2)\n'
             '    jobs = [workers._pool.submit(os.getpid) for _ in range(4)]\n'
             '    print(*sorted({job.result() for job in jobs}), flush=True)\n'
             '    time.sleep(60)\n')


def test_worker_processes_end_when_their_parent_is_killed():
    """A fit's worker processes end by themselves when the process that started them dies."""
    with _script(ORPHANING) as line:
        workers = [int(pid) for pid in line.split()]
        assert workers
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and any(_alive(pid) for pid in workers):
        time.sleep(0.2)
    assert not any(_alive(pid) for pid in workers)


def _alive(pid: int) -> bool:
    # A worker ended by itself is reaped by init; one left behind stays, sleeping.
    try:
        with open(f'/proc/{pid}/stat') as stat:
            return stat.read().split(')')[-1].split()[0] != 'Z'
    except FileNotFoundError:
        return False


@pytest.mark.slow
def test_an_identifier_killed_mid_run_ends_identify_with_one_line(tmp_path):
    """scripts/identify.py whose identifier dies says so in one line, with no traceback."""
    results = tmp_path / 'results'
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
    run = subprocess.Popen([sys.executable, str(ROOT / 'scripts' / 'identify.py'), '--ideal',
                            '--results', str(results)], stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True, env=env, cwd=ROOT)
    try:
        for line in run.stdout:
            if 'experiment' in line:
                break
        identifier = _process_with(f'results_dir:={results}')
        os.kill(identifier, signal.SIGKILL)
        output = run.communicate(timeout=120)[0]
    finally:
        run.kill()
        run.wait()
    assert run.returncode == 1
    assert 'Traceback' not in output
    assert 'not identified: identifier exited with -9' in output


def _process_with(argument: str) -> int:
    for entry in Path('/proc').iterdir():
        try:
            cmdline = (entry / 'cmdline').read_bytes().split(b'\0')
        except (FileNotFoundError, PermissionError, NotADirectoryError):
            continue
        if argument.encode() in cmdline:
            return int(entry.name)
    raise AssertionError(f'no process has the argument {argument}')
