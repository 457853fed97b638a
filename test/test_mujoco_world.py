"""The MuJoCo world (no ROS) against Pinocchio, pybullet and the pendulum; the joint drive."""

import math
from pathlib import Path

from natosc_ros.core import arm_from_dict, ArmFileError, CommandError, find_config, load_arm
from natosc_ros.core.dynamics.model import build_model
import numpy as np
from physics import bar_inertia_about_joint, measured_period, planar_holding_torque
import pinocchio as pin
import pytest
from scipy.special import ellipk
from sim_node.engines import open_world
from sim_node.mujoco_world import MujocoWorld
from sim_node.world import ArmWorld, WorldOptions
import yaml

G = 9.81
#: The 1-DOF bar of the paper: 1 kg, 0.25 m, its centre of mass at 0.125 m.
BAR = {'length': 0.25, 'mass': 1.0, 'effort_limit': 10.0}
ENGINES = [ArmWorld, MujocoWorld]


def bar(**keys):
    """Give the paper's 1-DOF bar with extra top-level keys (drive terms, gravity)."""
    return arm_from_dict({'links': [BAR], **keys})


def config_with(name, **keys):
    """Load a config/ arm with extra top-level keys, its URDF resolved against config/."""
    path = Path(find_config(name))
    data = {**yaml.safe_load(path.read_text()), **keys}
    return arm_from_dict(data, source=path.name, base_dir=path.parent)


def run(world, steps, torque):
    t, q = [], []
    state = world.state()
    for _ in range(steps):
        state = world.step(torque(state))
        t.append(state.time)
        q.append(state.position.copy())
    return np.array(t), np.array(q)


def discrete_period(period, dt):
    """Period [s] of a harmonic oscillator under semi-implicit Euler at step dt [s]."""
    omega = 2.0 * math.pi / period
    return math.pi * dt / math.asin(omega * dt / 2.0)


@pytest.mark.parametrize('name', ['arm_3dof_offaxis.yaml', 'panda.yaml'])
def test_gravity_and_mass_matrix_with_armature_equal_pinocchios(name):
    """At random poses in the limits MuJoCo's g(q) and A(q) + diag(Ia) equal Pinocchio's."""
    rng = np.random.default_rng(7)
    probe = load_arm(find_config(name))
    armature = rng.uniform(0.01, 0.2, probe.dof)
    arm = config_with(name, armature=armature.tolist())
    model = build_model(arm)
    # Pinocchio's crba puts model.armature on the diagonal.
    model.armature[:] = armature
    data = model.createData()
    # The planar arms' URDF limits are +-3 pi: one turn either way is every pose.
    low = np.maximum(model.lowerPositionLimit, -math.pi)
    high = np.minimum(model.upperPositionLimit, math.pi)
    with MujocoWorld(arm) as world:
        for q in rng.uniform(low, high, size=(10, arm.dof)):
            np.testing.assert_allclose(world.holding_torque(q),
                                       pin.computeGeneralizedGravity(model, data, q),
                                       rtol=0.0, atol=1e-12, err_msg=f'g at {q}')
            expected = pin.crba(model, data, q)
            expected = np.triu(expected) + np.triu(expected, 1).T
            np.testing.assert_allclose(world.mass_matrix(q), expected, rtol=0.0, atol=1e-12,
                                       err_msg=f'A at {q}')


@pytest.mark.parametrize('substeps', [1, 10])
def test_free_swing_of_a_2dof_arm_matches_pybullet(substeps):
    """Without armature a 2-DOF arm swinging freely for 0.5 s follows pybullet's path."""
    arm = load_arm(find_config('arm_2dof_unequal.yaml'))
    paths = []
    for engine in ENGINES:
        with engine(arm, options=WorldOptions(physics_substeps=substeps)) as world:
            world.reset([math.pi / 2.0 + 0.3, -0.5])
            paths.append(run(world, 50, lambda s: [0.0, 0.0])[1])
    # Both are semi-implicit Euler on the same rigid bodies: the same path, to rounding.
    assert np.ptp(paths[0], axis=0).min() > 1.0
    np.testing.assert_allclose(paths[1], paths[0], rtol=0.0, atol=1e-10)


def test_driver_options_read_the_same_on_both_engines():
    """Delay, ripple, encoder, noise and differenced filtered velocities match pybullet's."""
    options = WorldOptions(command_delay=2, effort_noise=0.01, encoder_resolution=1e-5,
                           position_noise=1e-4, velocity_source='difference',
                           velocity_cutoff=20.0, physics_substeps=5, seed=4)
    arm = load_arm(find_config('arm_2dof.yaml'))
    records = []
    for engine in ENGINES:
        with engine(arm, options=options) as world:
            # 40 steps: joint 2 nears its URDF limit of -3 pi by step 50, where the engines'
            # limit constraints differ (pybullet's is stiff, MuJoCo's soft).
            states = [world.step([0.3, -0.2]) for _ in range(40)]
            records.append(np.array([np.r_[s.position, s.velocity, s.effort] for s in states]))
    assert np.max(np.abs(records[0][:, 2:4])) > 0.1
    np.testing.assert_allclose(records[1], records[0], rtol=0.0, atol=1e-9)


def test_armature_lengthens_the_pendulum_period():
    """A hanging bar with armature Ia swings at 4 sqrt((I + Ia) / (m g c)) K(sin^2(a / 2))."""
    armature, amplitude = 0.01, 0.01
    with MujocoWorld(bar(armature=armature)) as world:
        world.reset([math.pi + amplitude])
        t, q = run(world, 2000, lambda s: [0.0])
    inertia = bar_inertia_about_joint(1.0, 0.25) + armature
    exact = 4.0 * math.sqrt(inertia / (G * 0.125)) * ellipk(math.sin(amplitude / 2.0) ** 2)
    # Measured: 3e-8 off the period of semi-implicit Euler at 10 ms, 1.7e-4 off the exact one.
    assert measured_period(t, q[:, 0] - math.pi) == pytest.approx(
        discrete_period(exact, 0.01), rel=1e-6)


@pytest.mark.parametrize('engine', ENGINES)
def test_torque_offset_moves_the_held_equilibrium(engine):
    """Under a PD about the hanging pose an offset o settles it at x: kp x + m g c sin x = o."""
    x, kp, kd = 0.1, 2.0, 0.3
    offset = kp * x + 1.0 * G * 0.125 * math.sin(x)
    with engine(bar(torque_offset=offset)) as world:
        world.reset([math.pi])
        _, q = run(world, 1000,
                   lambda s: [-kp * (s.position[0] - math.pi) - kd * s.velocity[0]])
    assert q[-1, 0] - math.pi == pytest.approx(x, abs=1e-9)


@pytest.mark.parametrize('engine', ENGINES)
def test_reported_effort_and_holding_torque_leave_the_offset_out(engine):
    """With an offset, effort is the clamped command and holding_torque the bare g(q)."""
    with engine(bar(torque_offset=-0.7)) as world:
        state = world.step([20.0])
        held = world.holding_torque([0.4])
    np.testing.assert_array_equal(state.effort, [10.0])
    np.testing.assert_allclose(held, planar_holding_torque([0.4], [0.25], [1.0], [(0.125, 0.0)]),
                               rtol=1e-12)


@pytest.mark.parametrize('engine', ENGINES)
def test_file_damping_and_viscous_friction_add(engine):
    """The arm file's damping plus viscous_friction b damp a swing as exp(-b t / (2 I))."""
    damping, viscous = 0.0015, 0.0005
    with engine(bar(damping=damping),
                options=WorldOptions(viscous_friction=[viscous])) as world:
        world.reset([math.pi + 0.01])
        t, q = run(world, 4000, lambda s: [0.0])
    x = q[:, 0] - math.pi
    peaks = [i for i in range(1, len(x) - 1) if x[i - 1] < x[i] >= x[i + 1]]
    rate = -np.polyfit(t[peaks], np.log(x[peaks]), 1)[0]
    assert rate == pytest.approx((damping + viscous) / (2.0 * bar_inertia_about_joint(1, 0.25)),
                                 rel=0.02)


@pytest.mark.parametrize('engine', ENGINES)
@pytest.mark.parametrize('substeps', [1, 10])
def test_file_frictionloss_and_coulomb_friction_add(engine, substeps):
    """The file's frictionloss plus coulomb_friction f hold below f; above, (tau - f) / I acts."""
    f = 0.05
    weightless = bar(gravity=0.0, frictionloss=0.03)
    options = WorldOptions(coulomb_friction=[0.02], physics_substeps=substeps)
    with engine(weightless, options=options) as world:
        world.reset([0.0])
        held = [world.step([0.8 * f]).position[0] for _ in range(50)]
        assert max(abs(p) for p in held) < 1e-9
        _, q = run(world, 20, lambda s: [1.5 * f])
    acceleration = 0.5 * f / bar_inertia_about_joint(1.0, 0.25)
    h, n = 0.01 / substeps, 20 * substeps  # semi-implicit Euler from rest at the substep
    assert q[-1, 0] == pytest.approx(acceleration * h * h * n * (n + 1) / 2.0, rel=1e-3)


@pytest.mark.parametrize('drive, atol', [
    ({'damping': 0.05, 'armature': [0.02, 0.01]}, 1e-12), ({'frictionloss': 0.1}, 1e-9)])
def test_brake_stops_a_moving_arm_with_its_drive_in_one_step(drive, atol):
    """Within its torque, the brake stops a moving arm (damping, armature, friction loss)."""
    arm = config_with('arm_2dof.yaml', **drive)
    with MujocoWorld(arm) as world:
        run(world, 3, lambda s: [0.0, 0.0])
        moving = world.true_velocities()
        world.set_brake(True)
        world.step([5.0, -5.0])
        stopped = world.true_velocities()
    # Slow enough that (A + diag(Ia)) dq / dt + g stays within the 10 N.m limits.
    assert np.min(np.abs(moving)) > 0.05
    np.testing.assert_allclose(stopped, [0.0, 0.0], rtol=0.0, atol=atol)


def test_brake_holds_a_falling_arm_against_gravity():
    """Engaged, the brake brings the falling 2-DOF arm to rest and then holds it exactly."""
    arm = config_with('arm_2dof.yaml', damping=0.05, armature=[0.02, 0.01])
    with MujocoWorld(arm, options=WorldOptions(physics_substeps=10)) as world:
        run(world, 30, lambda s: [0.0, 0.0])
        assert np.max(np.abs(world.true_velocities())) > 1.0
        world.set_brake(True)
        run(world, 10, lambda s: [5.0, -5.0])
        held = world.true_positions()
        _, q = run(world, 1000, lambda s: [5.0, -5.0])
        velocity = world.true_velocities()
        effort = world.state().effort
    assert np.max(np.abs(planar_holding_torque(held, [0.25] * 2, [1.0] * 2,
                                               [(0.125, 0.0)] * 2))) > 0.5
    assert np.max(np.abs(q - held)) < 1e-12
    np.testing.assert_allclose(velocity, [0.0, 0.0], rtol=0.0, atol=1e-12)
    np.testing.assert_array_equal(effort, [0.0, 0.0])


def test_brake_slips_where_gravity_exceeds_its_torque():
    """A bar whose gravity torque exceeds the effort limit slips at (m g c - limit) / (I + Ia)."""
    limit, armature = 0.5, 0.01
    slipping = arm_from_dict({'links': [{**BAR, 'effort_limit': limit}], 'armature': armature})
    with MujocoWorld(slipping) as world:
        world.reset([math.pi / 2.0])
        world.set_brake(True)
        velocity = world.step([0.0]).velocity[0]
    acceleration = (1.0 * G * 0.125 - limit) / (bar_inertia_about_joint(1.0, 0.25) + armature)
    assert velocity == pytest.approx(acceleration * 0.01, rel=1e-9)


def test_reset_puts_the_arm_at_rest():
    """After a reset the MuJoCo arm is at the given positions with zero velocity."""
    with MujocoWorld(load_arm(find_config('arm_3dof.yaml'))) as world:
        run(world, 100, lambda s: [0.0, 0.0, 0.0])
        state = world.reset([0.1, -0.2, 0.3])
    np.testing.assert_allclose(state.position, [0.1, -0.2, 0.3], atol=1e-12)
    np.testing.assert_array_equal(state.velocity, [0.0, 0.0, 0.0])


def test_pybullet_refuses_an_armature_and_names_mujoco():
    """An armature is refused by pybullet, the message naming the key and engine mujoco."""
    with pytest.raises(ArmFileError, match=r'armature: pybullet cannot.*engine: mujoco'):
        ArmWorld(bar(armature=0.01))


def test_mujoco_refuses_the_gui():
    """The MuJoCo world has no GUI: gui is refused by name."""
    with pytest.raises(CommandError, match='gui'):
        MujocoWorld(bar(), options=WorldOptions(gui=True))


def test_an_unknown_engine_is_refused_by_name():
    """open_world names the engines it knows when given another."""
    with pytest.raises(CommandError, match=r"engine must be one of \('pybullet', 'mujoco'\)"):
        open_world('ode', bar())


def test_bad_option_is_refused_by_name_on_mujoco():
    """The driver's option checks are the same on MuJoCo: a bad one is refused by name."""
    with pytest.raises(CommandError, match='viscous_friction'):
        MujocoWorld(bar(), options=WorldOptions(viscous_friction=[0.1, 0.1]))
