"""
The simulated torque-controlled arm on MuJoCo, no ROS: the same arm and driver as pybullet's.

MuJoCo compiles the arm's URDF itself (the planar arms' generated text, or a URDF arm's
file), told by a ``<mujoco><compiler .../></mujoco>`` element to take every inertial from
the file and none from the geometry. Contacts are off (the links never touch in pybullet
either, which has no self-collision without a flag); the URDF's joint limits are kept, as
pybullet keeps them. Unlike pybullet, MuJoCo simulates the joint drive of the arm file
whole: ``armature`` (rotor inertia on the mass matrix's diagonal), ``damping`` (implicit,
in the integrator) and ``frictionloss`` (Coulomb friction as a constraint, made as stiff as
MuJoCo's step allows: :data:`FRICTION_TIME_CONSTANT_STEPS`), each with the simulator's
``viscous_friction`` and ``coulomb_friction`` added.

Integration is ``implicitfast``: semi-implicit Euler (velocity, then position with the new
velocity, as pybullet's) with the damping taken implicitly, so a stiff damping cannot make
it unstable.
"""

from typing import Tuple
from xml.etree import ElementTree

import mujoco
from natosc_ros.core import ArmDescription, CommandError, NatoscError
import numpy as np

from .driver import DriverWorld

#: Time constant of the friction-loss constraint, in MuJoCo steps: its shortest stable one.
#: MuJoCo's default of 20 ms makes dry friction soft: for 20 ms about each velocity reversal
#: the constraint cancels a share of the joint's acceleration, which a fit sees as extra
#: inertia (measured on the unequal 2-DOF arm under the real-arm preset: ZZR_1 1.1 % and a
#: rotor's armature 4 % high; with 2 steps, 5e-4 and 0.3 %). A real joint's stiction holds
#: through the stiffness of its gearbox, far faster than 20 ms.
FRICTION_TIME_CONSTANT_STEPS = 2.0

#: Iterations of MuJoCo's no-slip solver, run when a joint has Coulomb friction: without it
#: frictionloss is a soft constraint, and a joint held below its friction creeps (about
#: 1e-3 rad in half a second on the 1-DOF bar); with it the friction holds, as pybullet's.
NOSLIP_ITERATIONS = 10


def mujoco_urdf(urdf: str) -> str:
    """
    Prepare a URDF for MuJoCo's compiler: the file's inertials as they are, and no geometry.

    :param urdf: URDF text.
    :return: The same robot without visual and collision elements, and with a
        ``<mujoco><compiler/></mujoco>`` element that takes every inertial from the file.
    :raises ElementTree.ParseError: If the text is not XML.
    """
    robot = ElementTree.fromstring(urdf)
    # With contacts off no geometry acts; left in, a mesh MuJoCo cannot find (a package://
    # path) would stop the compiler for nothing.
    for link in robot.iter('link'):
        for element in link.findall('visual') + link.findall('collision'):
            link.remove(element)
    extension = ElementTree.Element('mujoco')
    ElementTree.SubElement(extension, 'compiler', {
        # A body per link: a link on a fixed joint merged into its parent would be the same
        # dynamics, but not the same bodies as pybullet's and Pinocchio's.
        'fusestatic': 'false',
        # The file's inertials as they are: never from the geoms, never "balanced", never
        # bounded from below.
        'inertiafromgeom': 'false', 'balanceinertia': 'false', 'boundmass': '0',
        'boundinertia': '0', 'discardvisual': 'true', 'angle': 'radian'})
    robot.insert(0, extension)
    return ElementTree.tostring(robot, encoding='unicode')


def compile_arm(arm: ArmDescription,
                timestep: float) -> Tuple[mujoco.MjModel, np.ndarray, np.ndarray]:
    """
    Compile an arm's URDF into a MuJoCo model with only gravity and the drive acting.

    :param arm: The arm; its drive keys set the armature, damping and friction loss.
    :param timestep: MuJoCo's step [s].
    :return: The model, and each of ``arm.joint_names``' address in ``qpos`` and in
        ``qvel`` (the MuJoCo order may differ).
    :raises NatoscError: If MuJoCo refuses the URDF or its joints are not the arm's.
    """
    try:
        model = mujoco.MjModel.from_xml_string(mujoco_urdf(arm.urdf))
    except (ValueError, ElementTree.ParseError) as err:
        raise NatoscError(f'{arm.source}: MuJoCo cannot compile the URDF ({err})') from None
    joints = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
              for name in arm.joint_names]
    if -1 in joints or model.nv != arm.dof:
        raise NatoscError(f'{arm.source}: MuJoCo made {model.nv} degrees of freedom of the '
                          f'URDF, not the joints {list(arm.joint_names)}')
    model.opt.timestep = timestep
    model.opt.gravity[:] = (0.0, 0.0, -arm.gravity)
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    qpos = np.array(model.jnt_qposadr[joints])
    dofs = np.array(model.jnt_dofadr[joints])
    # The drive is the arm file's, not the URDF's <dynamics> (pybullet ignores those too).
    model.dof_armature[dofs] = arm.armature
    model.dof_damping[dofs] = arm.damping
    model.dof_frictionloss[dofs] = arm.frictionloss
    model.dof_solref[dofs, 0] = FRICTION_TIME_CONSTANT_STEPS * timestep
    return model, qpos, dofs


class MujocoWorld(DriverWorld):
    """A MuJoCo arm under pure torque control with a fixed time step."""

    engine = 'mujoco'

    def _open(self) -> None:
        """Compile the arm, with the simulator's friction on top of the arm file's."""
        if self.options.gui:
            raise CommandError('gui: the mujoco engine has no GUI in sim_node; '
                               'use "engine: pybullet" for one')
        self._model, self._qpos, self._dofs = compile_arm(self.arm, self.substep)
        model = self._model
        model.dof_damping[self._dofs] = self._viscous
        model.dof_frictionloss[self._dofs] = self._coulomb
        if self._coulomb.any():
            model.opt.noslip_iterations = NOSLIP_ITERATIONS
        self._data = mujoco.MjData(model)
        # g(q) and A(q) are computed here, so that asking for them leaves the arm as it was.
        self._scratch = mujoco.MjData(model)
        self._full = np.zeros((model.nv, model.nv))
        self._bias = np.zeros(model.nv)

    def _advance(self, applied: np.ndarray) -> np.ndarray:
        model, data = self._model, self._data
        if self._vendor is not None and not self._braked:
            # The robot's gravity model follows the pose substep by substep.
            motors = np.zeros(self.dof)
            for _ in range(self._substeps):
                motor = self._motor_torque(applied, data.qpos[self._qpos])
                motors += motor
                data.qfrc_applied[self._dofs] = motor
                mujoco.mj_step(model, data)
            return motors / self._substeps
        data.qfrc_applied[self._dofs] = applied
        if not self._braked:
            # Held over the substeps; the damping and friction are the model's own.
            mujoco.mj_step(model, data, nstep=self._substeps)
            return applied
        # The friction loss is a constraint solved after the smooth forces: on top of a brake
        # that already stops the joints it overshot, and they rang down over 70 steps instead
        # of 2. While braked the brake takes the friction's part, up to its capacity plus it.
        friction = model.dof_frictionloss[self._dofs].copy()
        model.dof_frictionloss[self._dofs] = 0.0
        try:
            for _ in range(self._substeps):
                # Split step: the brake torque needs this substep's M(q) and bias force.
                mujoco.mj_step1(model, data)
                data.qfrc_applied[self._dofs] = applied + self._brake_torque(applied, friction)
                mujoco.mj_step2(model, data)
        finally:
            model.dof_frictionloss[self._dofs] = friction
        return applied

    def _brake_torque(self, acting: np.ndarray, friction: np.ndarray) -> np.ndarray:
        # The torque that, with the others acting, leaves the joints at rest after this
        # substep, up to the brake's capacity and the joint's friction (switched off in the
        # solver meanwhile). implicitfast integrates
        # (M + h D) (v' - v) / h = tau - c - g - D v (D the damping, M with the armature), so
        # v' = 0 takes tau = c + g - M v / h: the damping drops out, being evaluated at v'.
        model, data = self._model, self._data
        mujoco.mj_fullM(model, data, self._full)
        velocity = data.qvel[self._dofs]
        inertia = self._full[np.ix_(self._dofs, self._dofs)]
        stop = data.qfrc_bias[self._dofs] - inertia @ velocity / self.substep
        return np.clip(stop - acting, -(self._limits + friction), self._limits + friction)

    def _place(self, q: np.ndarray) -> None:
        # From MuJoCo's reset state, so that no solver warm start carries over a reset.
        mujoco.mj_resetData(self._model, self._data)
        self._data.qpos[self._qpos] = q
        mujoco.mj_forward(self._model, self._data)

    def _joint_states(self) -> Tuple[np.ndarray, np.ndarray]:
        # Fancy indexing copies: the state never aliases MuJoCo's buffers.
        return self._data.qpos[self._qpos], self._data.qvel[self._dofs]

    def _at_rest(self, q: np.ndarray) -> mujoco.MjData:
        scratch = self._scratch
        scratch.qpos[self._qpos] = q
        scratch.qvel[:] = 0.0
        # Kinematics, the composite inertias and M(q); no velocities or forces needed.
        mujoco.mj_fwdPosition(self._model, scratch)
        return scratch

    def _gravity(self, q: np.ndarray) -> np.ndarray:
        # Recursive Newton-Euler at rest without the acceleration term: g(q) alone.
        mujoco.mj_rne(self._model, self._at_rest(q), 0, self._bias)
        return self._bias[self._dofs].copy()

    def _inertia(self, q: np.ndarray) -> np.ndarray:
        mujoco.mj_fullM(self._model, self._at_rest(q), self._full)
        return self._full[np.ix_(self._dofs, self._dofs)].copy()

    def close(self) -> None:
        """Drop MuJoCo's model and data; the world cannot be used afterwards."""
        self._model = self._data = self._scratch = None
