"""A run's nodes keep to a ROS domain of their own: two runs on one machine never meet."""

import subprocess
import sys

from natosc_ros.core import NatoscError
from natosc_ros.rig import claim_domain, release_domain
import pytest

HOLDER = ('import time\n'
          'from natosc_ros.rig import claim_domain\n'
          'print(claim_domain(), flush=True)\n'
          'time.sleep(60)\n')


def test_a_domain_another_run_holds_is_refused_and_a_free_one_is_given():
    """Asking for another process's domain is refused with the reason; any free one works."""
    holder = subprocess.Popen([sys.executable, '-c', HOLDER], stdout=subprocess.PIPE,
                              text=True)
    try:
        domain = int(holder.stdout.readline())
        with pytest.raises(NatoscError, match=f'ROS_DOMAIN_ID {domain} is in use'):
            claim_domain(domain)
        free = claim_domain()
        assert free != domain
        release_domain(free)
    finally:
        holder.kill()
        holder.wait()
