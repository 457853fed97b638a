"""The identifier without a reset: planned moves to each release, a measured settle, a park."""

import json

from natosc_ros.core import find_config, load_arm
from natosc_ros.core.dynamics.moves import move_limits
import numpy as np
from pose_rig import assert_planar_goals
import pytest
from rclpy.parameter import Parameter
from std_msgs.msg import String
from test_identifier import FINE_PHYSICS, offaxis_base_parameters, results_dir, Rig
import yaml

#: The off-axis 2-DOF arm at its file's 10 ms step, started folded, far from every pose.
FOLDED = [1.0, -1.3]
POSES = {'arm': 'arm_2dof_offaxis_prior.yaml', 'truth': 'arm_2dof_offaxis.yaml',
         'quick': {'poses_experiments': 3, 'poses_duration': 2.0, 'poses_placement': 'move'},
         'sim': [Parameter('initial_positions', value=FOLDED)],
         # Held where it starts, as a user's controller holds a real arm before the call.
         'controller': [Parameter('q0', value=FOLDED)]}


def events_of(rig):
    """Collect the controller's events in a list."""
    events = []
    rig.client.create_subscription(String, '/controller/events',
                                   lambda m: events.append(json.loads(m.data)), 100)
    return events


def test_without_the_reset_the_arm_is_moved_to_each_release_and_parked(ros, tmp_path):
    """Three planned moves, one per release, then one back to where the call found it."""
    rig = Rig(ros, tmp_path, **POSES, sim_node='')
    events = events_of(rig)
    response = rig.call('identify')
    assert response.success, response.message
    moved = [e for e in events if e['event'] == 'moved']
    assert len(moved) >= 4
    assert not [e for e in events if e['event'] == 'fall']
    # Where the call found it: held at FOLDED, off by the prior's gravity error.
    np.testing.assert_allclose(moved[-1]['goal'], FOLDED, atol=0.1)


def test_every_record_starts_at_its_release_near_the_planned_start(ros, tmp_path):
    """The first state of each record is within the settle tolerance of its planned start."""
    rig = Rig(ros, tmp_path, **POSES, sim_node='')
    response = rig.call('identify')
    assert response.success, response.message
    for entry in rig.messages:
        start = np.array(entry['start'])
        amplitude = np.max(np.abs(start - np.array(entry['q0'])))
        folder = tmp_path / results_dir(response).split('/')[-1]
        trace = np.loadtxt(folder / 'traces' / f'experiment_{entry["experiment"]:03d}.csv',
                           delimiter=',', skiprows=1)
        assert np.max(np.abs(trace[0, 1:3] - start)) <= max(0.02, 0.5 * amplitude)


def test_a_move_the_arm_cannot_follow_fails_the_call_naming_the_joint(ros, tmp_path):
    """A move tolerance of 1 mrad: the fall guard stops the first move; the call says so."""
    rig = Rig(ros, tmp_path, **POSES, sim_node='')
    rig.controller.set_parameters([Parameter('move_tolerance', value=0.001)])
    response = rig.call('identify')
    assert not response.success
    assert 'left the planned reference' in response.message
    assert 'the fall guard held the arm' in response.message


def test_an_arm_that_does_not_settle_in_time_fails_the_call_with_the_figures(ros, tmp_path):
    """A hold of 8 rad/s and 0.1 s to settle: the call names the joint still moving."""
    rig = Rig(ros, tmp_path, **POSES, sim_node='', placement_omega=8.0, settle_timeout=0.1)
    response = rig.call('identify')
    assert not response.success
    assert 'did not settle at its release' in response.message
    assert 'rad from its release pose' in response.message


@pytest.mark.slow
def test_the_unequal_arm_is_identified_without_the_reset_from_a_folded_start(ros, tmp_path):
    """1 kHz on 0.1 ms physics, started folded, no reset: the planar goals hold."""
    rig = Rig(ros, tmp_path, 'arm_2dof_unequal_prior.yaml', truth='arm_2dof_unequal.yaml',
              sim=[*FINE_PHYSICS, Parameter('initial_positions', value=FOLDED)], quick={},
              controller=[Parameter('q0', value=FOLDED)], sim_node='', poses_placement='move')
    response = rig.call('identify', timeout=1800.0)
    assert response.success, response.message
    folder = tmp_path / results_dir(response).split('/')[-1]
    identified = yaml.safe_load((folder / 'identified.yaml').read_text())
    assert_planar_goals(identified['base_parameters'],
                        offaxis_base_parameters('arm_2dof_unequal.yaml'), 1e-3, 5e-3)


def test_preview_moves_through_the_planned_poses_within_the_limits_releasing_none(
        ros, tmp_path):
    """Every planned pose then park, no experiment; peak velocities within move_speed."""
    rig = Rig(ros, tmp_path, **POSES, sim_node='')
    events = events_of(rig)
    response = rig.call('preview')
    assert response.success, response.message
    folder = tmp_path / results_dir(response).split('/')[-1]
    moves = [json.loads(line) for line in (folder / 'moves.jsonl').read_text().splitlines()]
    # Where it was (no park in this arm file), three poses, back.
    assert [m['to'] for m in moves][-1] == 'park' and len(moves) == 4
    assert not (folder / 'experiments.jsonl').exists()
    modes = {e.get('mode') for e in events if e['event'] == 'configured'}
    assert modes <= {'hold', 'move'}
    arm = load_arm(find_config(POSES['arm']))
    limits = move_limits(arm, np.full(2, -np.inf), np.full(2, np.inf))
    # The reference peaks at speed x limit; the measured arm follows it within 10 %.
    peak = np.max([m['peak_velocity'] for m in moves], axis=0)
    assert np.all(peak <= 1.1 * limits.speed * limits.velocity)
