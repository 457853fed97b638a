"""
The arm description: one YAML format for the paper's planar bars or any URDF arm.

A planar arm has ``n`` links in the vertical x-z plane, every joint axis along +y, and
``q = 0`` upright (each link along +z of its parent). Positive ``q`` turns a link from +z
towards +x. Per link the file gives its length [m], mass [kg], centre of mass along and across
the link [m], inertia about the centre of mass [kg.m^2] and the joint's effort limit [N.m].
A URDF arm names its file instead; joint names and effort limits then come from the URDF.
Either kind may give each joint's drive: the rotor's armature [kg.m^2], viscous damping
[N.m.s/rad], Coulomb friction [N.m] and a torque offset on the commands [N.m].

Both sides build from the :class:`ArmDescription` this module returns: the simulator its
true body, the controller its Pinocchio model (whose inertial parameters it then overwrites
with the estimates).
"""

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence, Tuple
from xml.sax.saxutils import quoteattr

import numpy as np
import yaml

from ..exceptions import ArmFileError

#: Position limit written into generated URDF joints [rad]: wide enough never to bind
#: before the fall guard does, finite because a revolute joint needs one.
PLANAR_POSITION_LIMIT = 3.0 * math.pi

#: The joint drive's keys, each one number for every joint or a list of one per joint, and
#: whether a value must be >= 0 [kg.m^2], [N.m.s/rad], [N.m], [N.m].
DRIVE_KEYS = {'armature': True, 'damping': True, 'frictionloss': True, 'torque_offset': False}
_TOP_KEYS = frozenset({'name', 'time_step', 'gravity', 'links', 'urdf', 'effort_limits',
                       'velocity_limits', 'acceleration_limits', 'move_speed', 'park',
                       *DRIVE_KEYS})
_LINK_KEYS = frozenset({'name', 'joint', 'length', 'mass', 'com', 'inertia', 'effort_limit'})


@dataclass(frozen=True)
class PlanarLink:
    """
    One bar of a planar arm, in its own frame (joint at the origin, link along +z).

    :ivar length: Distance from this joint to the next one [m].
    :ivar mass: Link mass [kg].
    :ivar com: Centre of mass (along the link, across it towards +x) [m].
    :ivar inertia: Principal moments about the centre of mass (xx, yy, zz) [kg.m^2];
        yy is the one about the joint axis.
    :ivar effort_limit: Largest torque the joint can apply, either sign [N.m].
    :ivar name: Link name in the generated URDF.
    :ivar joint: Name of the joint that moves this link.
    """

    length: float
    mass: float
    com: Tuple[float, float]
    inertia: Tuple[float, float, float]
    effort_limit: float
    name: str
    joint: str

    @property
    def inertia_about_joint(self) -> float:
        """
        Moment of inertia about the joint axis (parallel-axis theorem).

        :return: ``I_yy + m (c_along^2 + c_across^2)`` [kg.m^2].
        """
        along, across = self.com
        return self.inertia[1] + self.mass * (along * along + across * across)


@dataclass(frozen=True, eq=False)
class ArmDescription:
    """
    A validated, immutable arm: what both the simulator and the controller build from.

    :ivar name: Robot name.
    :ivar source: The file it came from (for messages).
    :ivar urdf: The URDF text of the arm.
    :ivar joint_names: Names of the actuated joints, base to tip.
    :ivar effort_limits: Per joint effort limit [N.m] (read-only array).
    :ivar time_step: Control and physics time step [s].
    :ivar gravity: Magnitude of gravity along -z [m/s^2].
    :ivar links: The planar links, base to tip; empty for a URDF arm.
    :ivar urdf_path: The URDF file of a URDF arm (its meshes resolve against it), else None.
    :ivar velocity_limits: Per joint velocity limit of planned moves [rad/s]; None: the
        URDF's, else the default (:mod:`.moves`).
    :ivar acceleration_limits: Per joint acceleration limit of planned moves [rad/s^2];
        None: the default.
    :ivar move_speed: Share of those limits a planned move uses [-].
    :ivar park: Where the arm waits before the first and after the last experiment [rad];
        None: where it was when the identification started.
    :ivar urdf_velocity_limits: The URDF's velocity limits [rad/s]; None for a planar arm.
    :ivar armature: Per joint rotor inertia through the gearbox, on the diagonal of the mass
        matrix [kg.m^2] (read-only array; zeros unless the file gives it).
    :ivar damping: Per joint viscous friction of the drive [N.m.s/rad].
    :ivar frictionloss: Per joint Coulomb friction of the drive [N.m].
    :ivar torque_offset: Per joint torque added to every command before the arm applies it
        [N.m] (either sign).
    """

    name: str
    source: str
    urdf: str
    joint_names: Tuple[str, ...]
    effort_limits: np.ndarray
    time_step: float
    gravity: float
    links: Tuple[PlanarLink, ...] = ()
    urdf_path: Optional[str] = None
    velocity_limits: Optional[np.ndarray] = None
    acceleration_limits: Optional[np.ndarray] = None
    move_speed: float = 0.2
    park: Optional[np.ndarray] = None
    urdf_velocity_limits: Optional[np.ndarray] = None
    armature: Optional[np.ndarray] = None
    damping: Optional[np.ndarray] = None
    frictionloss: Optional[np.ndarray] = None
    torque_offset: Optional[np.ndarray] = None

    def __post_init__(self):
        """Give the drive terms left out their default: zero on every joint."""
        for key in DRIVE_KEYS:
            if getattr(self, key) is None:
                # A frozen dataclass: the one way to fill a field after __init__.
                object.__setattr__(self, key, _frozen(np.zeros(len(self.joint_names))))

    @property
    def dof(self) -> int:
        """
        Count the actuated joints.

        :return: Number of joints.
        """
        return len(self.joint_names)

    @property
    def is_planar(self) -> bool:
        """
        Tell whether the arm is one of the generated planar bar arms.

        :return: True for a planar arm.
        """
        return bool(self.links)


def default_initial_positions(dof: int, amplitude: float = math.radians(15.0)) -> np.ndarray:
    """
    Give the paper's initial displacement: +-15 deg with alternating signs (paper III-C).

    :param dof: Number of joints.
    :param amplitude: Magnitude of each joint's displacement [rad].
    :return: ``[+a, -a, +a, ...]`` [rad].
    """
    return amplitude * np.array([1.0 if i % 2 == 0 else -1.0 for i in range(dof)])


def load_arm(path: str | Path) -> ArmDescription:
    """
    Read and validate an arm YAML file.

    :param path: The file.
    :return: The arm description.
    :raises ArmFileError: If the file is missing, is not YAML, or any key is wrong; the
        message names the file, the key and what is wrong.
    """
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ArmFileError(source, '', _not_found()) from None
    except OSError as err:
        raise ArmFileError(source, '', f'cannot read the arm file ({err.strerror})') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, 'problem_mark', None)
        where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        raise ArmFileError(source, '', f'not valid YAML{where}') from None
    if data is None:
        raise ArmFileError(source, '', 'the file is empty')
    return arm_from_dict(data, source=source, base_dir=path.parent)


def _not_found() -> str:
    """Say where an arm file was looked for, and which arms the package ships."""
    from ..resources import share_directories

    folders = [share / 'config' for share in share_directories()]
    shipped = sorted({f.stem for folder in folders for f in folder.glob('*.yaml')
                      if not f.stem.startswith(('identifier', 'real_arm'))})
    where = ', '.join(str(folder) for folder in folders) or 'no installed config/'
    return (f'no such file (looked in the working directory and in {where}); the arms in '
            f'config/: {", ".join(shipped)}')


def arm_from_dict(data: Any, source: str = '<arm>',
                  base_dir: Optional[Path] = None) -> ArmDescription:
    """
    Validate an arm description already parsed from YAML.

    :param data: The parsed mapping.
    :param source: Where it came from, for error messages.
    :param base_dir: Directory a relative ``urdf`` path resolves against (default: cwd).
    :return: The arm description.
    :raises ArmFileError: Naming the key and what is wrong.
    """
    if not isinstance(data, Mapping):
        raise ArmFileError(source, '', f'expected a mapping of keys, got {_kind(data)}')
    # Every problem of the file is reported at once, so a user fixes them in one pass.
    problems = _Problems(source)
    problems.check(_reject_unknown, data, _TOP_KEYS, source, '')
    name = data.get('name', Path(source).stem if source != '<arm>' else 'arm')
    if not isinstance(name, str) or not name.strip():
        problems.add('name', f'must be a non-empty string, got {name!r}')
        name = 'arm'
    time_step = problems.check(_number, data, 'time_step', source, 'time_step', default=0.01,
                               positive=True, fallback=0.01)
    if time_step > 0.1:
        problems.add('time_step', f'must be at most 0.1 s, got {time_step}')
    gravity = problems.check(_number, data, 'gravity', source, 'gravity', default=9.81,
                             positive=False, fallback=9.81)
    has_links, has_urdf = 'links' in data, 'urdf' in data
    if has_links == has_urdf:
        problems.add('', 'give exactly one of "links" (planar bars) or "urdf"')
        problems.raise_any()
    if has_links:
        if 'effort_limits' in data:
            problems.add('effort_limits', 'planar links give "effort_limit" per link instead')
        links = _planar_links(data['links'], source, problems)
        moves = _moves(data, len(links), source, problems,
                       np.full(len(links), -PLANAR_POSITION_LIMIT),
                       np.full(len(links), PLANAR_POSITION_LIMIT))
        moves.update(_drive(data, len(links), source, problems))
        problems.raise_any()
        return ArmDescription(
            name=name, source=source, urdf=planar_urdf(name, links),
            joint_names=tuple(link.joint for link in links),
            effort_limits=_frozen([link.effort_limit for link in links]),
            time_step=time_step, gravity=gravity, links=links, **moves)
    problems.raise_any()
    return _urdf_arm(data, name, source, base_dir, time_step, gravity)


def _moves(data: Mapping, n: int, source: str, problems: '_Problems', lower: np.ndarray,
           upper: np.ndarray) -> dict:
    """Read the keys of planned moves: limits, speed and the park pose."""
    values = {}
    for key in ('velocity_limits', 'acceleration_limits'):
        if key in data:
            values[key] = problems.check(_per_joint, data[key], n, source, key)
    if 'move_speed' in data:
        speed = problems.check(_number, data, 'move_speed', source, 'move_speed',
                               fallback=0.2)
        if speed is not None and speed > 1.0:
            problems.add('move_speed', f'must be in (0, 1] (a share of the limits), got {speed}')
        values['move_speed'] = speed
    if 'park' in data:
        park = problems.check(_vector, data['park'], n, source, 'park')
        if park is not None:
            park = np.array(park)
            for i in np.flatnonzero((park < lower) | (park > upper)):
                problems.add(f'park[{i}]', f'{park[i]} rad is outside the joint range '
                                           f'[{lower[i]:.4g}, {upper[i]:.4g}] rad')
            values['park'] = _frozen(park)
    return {k: v for k, v in values.items() if v is not None}


def _drive(data: Mapping, n: int, source: str, problems: '_Problems') -> dict:
    """Read the joint drive's keys that the file gives (the others stay zero)."""
    values = {}
    for key, non_negative in DRIVE_KEYS.items():
        if key in data:
            value = problems.check(_joint_values, data[key], n, source, key, non_negative)
            if value is not None:
                values[key] = value
    return values


def _joint_values(raw: Any, n: int, source: str, key: str, non_negative: bool) -> np.ndarray:
    """Read one finite number for every joint, or a list of one per joint."""
    if isinstance(raw, (list, tuple)):
        values = _vector(raw, n, source, key)
    elif isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise ArmFileError(source, key, f'must be a number or a list of {n} numbers, got '
                                        f'{_kind(raw)} {raw!r}')
    elif not math.isfinite(raw):
        raise ArmFileError(source, key, f'must be finite, got {raw}')
    else:
        values = (float(raw),) * n
    if non_negative and min(values) < 0.0:
        shown = list(values) if isinstance(raw, (list, tuple)) else values[0]
        raise ArmFileError(source, key, f'must be >= 0, got {shown}')
    return _frozen(values)


def _per_joint(raw: Any, n: int, source: str, key: str) -> np.ndarray:
    """Read one positive number for every joint, or a list of one per joint."""
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        return _frozen([_check_number(raw, source, key, True)] * n)
    values = _vector(raw, n, source, key)
    for i, value in enumerate(values):
        if not value > 0.0:
            raise ArmFileError(source, f'{key}[{i}]', f'must be > 0, got {value}')
    return _frozen(values)


def planar_urdf(name: str, links: Sequence[PlanarLink]) -> str:
    """
    Write the URDF of a planar arm: revolute joints about +y, links along +z.

    :param name: Robot name.
    :param links: The links, base to tip.
    :return: URDF text.
    """
    parts = [f'<?xml version="1.0"?>\n<robot name={quoteattr(name)}>',
             # An explicit zero inertial keeps pybullet from inventing a 1 kg base.
             '  <link name="base_link">\n    <inertial><mass value="0"/>'
             '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>\n'
             '  </link>']
    parent, offset = 'base_link', 0.0
    for link in links:
        along, across = link.com
        ixx, iyy, izz = link.inertia
        parts.append(
            f'  <joint name={quoteattr(link.joint)} type="revolute">\n'
            f'    <parent link={quoteattr(parent)}/>\n'
            f'    <child link={quoteattr(link.name)}/>\n'
            f'    <origin xyz="0 0 {offset!r}" rpy="0 0 0"/>\n'
            f'    <axis xyz="0 1 0"/>\n'
            f'    <limit lower="{-PLANAR_POSITION_LIMIT!r}" upper="{PLANAR_POSITION_LIMIT!r}"'
            f' effort="{link.effort_limit!r}" velocity="100.0"/>\n'
            f'  </joint>\n'
            f'  <link name={quoteattr(link.name)}>\n'
            f'    <inertial>\n'
            f'      <origin xyz="{across!r} 0 {along!r}" rpy="0 0 0"/>\n'
            f'      <mass value="{link.mass!r}"/>\n'
            f'      <inertia ixx="{ixx!r}" ixy="0" ixz="0" iyy="{iyy!r}" iyz="0"'
            f' izz="{izz!r}"/>\n'
            f'    </inertial>\n'
            f'    <visual>\n'
            f'      <origin xyz="0 0 {link.length / 2.0!r}" rpy="0 0 0"/>\n'
            f'      <geometry><cylinder radius="{link.length / 25.0!r}"'
            f' length="{link.length!r}"/></geometry>\n'
            f'    </visual>\n'
            f'  </link>')
        parent, offset = link.name, link.length
    parts.append('</robot>\n')
    return '\n'.join(parts)


def slender_bar_inertia(mass: float, length: float) -> Tuple[float, float, float]:
    """
    Give the inertia of a slender bar along z about its centre of mass.

    ``I_xx = I_yy = m L^2 / 12``; ``I_zz = m (L/100)^2 / 2`` (a rod of radius L/100), so the
    tensor stays physical without changing the planar dynamics, which only see I_yy.

    :param mass: Bar mass [kg].
    :param length: Bar length [m].
    :return: (I_xx, I_yy, I_zz) about the centre of mass [kg.m^2].
    """
    transverse = mass * length * length / 12.0
    return transverse, transverse, mass * (length / 100.0) ** 2 / 2.0


def _planar_links(raw: Any, source: str, problems: '_Problems') -> Tuple[PlanarLink, ...]:
    if not isinstance(raw, list) or not raw:
        problems.add('links', f'must be a non-empty list, got {_kind(raw)}')
        return ()
    links = []
    names = set()
    for i, item in enumerate(raw):
        key = f'links[{i}]'
        if not isinstance(item, Mapping):
            problems.add(key, f'must be a mapping, got {_kind(item)}')
            continue
        before = len(problems.found)
        check = problems.check
        check(_reject_unknown, item, _LINK_KEYS, source, key)
        length = check(_number, item, 'length', source, key + '.length', positive=True,
                       fallback=1.0)
        mass = check(_number, item, 'mass', source, key + '.mass', positive=True,
                     fallback=1.0)
        effort = check(_number, item, 'effort_limit', source, key + '.effort_limit',
                       positive=True, fallback=1.0)
        com = check(_vector, item.get('com', [length / 2.0, 0.0]), 2, source, key + '.com',
                    fallback=(0.0, 0.0))
        inertia = check(_inertia, item.get('inertia'), mass, length, source, key + '.inertia',
                        fallback=(1.0, 1.0, 1.0))
        link_name = check(_name, item, 'name', f'link_{i + 1}', source, key,
                          fallback=f'link_{i + 1}')
        joint_name = check(_name, item, 'joint', f'joint_{i + 1}', source, key,
                           fallback=f'joint_{i + 1}')
        for label in (link_name, joint_name):
            if label in names or label == 'base_link':
                problems.add(key, f'the name {label!r} is used twice')
            names.add(label)
        if len(problems.found) == before:
            links.append(PlanarLink(length=length, mass=mass, com=(com[0], com[1]),
                                    inertia=inertia, effort_limit=effort,
                                    name=link_name, joint=joint_name))
    return tuple(links)


class _Problems:
    """The problems of one arm file, collected so that all are reported at once."""

    def __init__(self, source: str):
        self.source = source
        self.found: list = []

    def add(self, key: str, problem: str) -> None:
        self.found.append(ArmFileError(self.source, key, problem))

    def check(self, function, *args, fallback: Any = None, **kwargs) -> Any:
        # A failed check gives a stand-in value, so that the checks after it still run.
        try:
            return function(*args, **kwargs)
        except ArmFileError as err:
            self.found.append(err)
            return fallback

    def raise_any(self) -> None:
        if not self.found:
            return
        first, rest = self.found[0], self.found[1:]
        more = ''.join(f'; {err.key + ": " if err.key else ""}{err.problem}' for err in rest)
        raise ArmFileError(self.source, first.key, first.problem + more)


def _inertia(raw: Any, mass: float, length: float, source: str,
             key: str) -> Tuple[float, float, float]:
    if raw is None:
        return slender_bar_inertia(mass, length)
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        # A single number is the moment about the joint axis; the others follow a bar.
        iyy = _check_number(raw, source, key, positive=True)
        bar = slender_bar_inertia(mass, length)
        values = (iyy, iyy, bar[2])
    else:
        values = _vector(raw, 3, source, key)
        for axis, value in zip('xyz', values):
            if not value > 0.0:
                raise ArmFileError(source, f'{key}[{"xyz".index(axis)}]',
                                   f'I_{axis}{axis} must be > 0 kg.m^2, got {value}')
    ixx, iyy, izz = values
    if ixx + iyy < izz or iyy + izz < ixx or izz + ixx < iyy:
        raise ArmFileError(
            source, key,
            f'principal moments {list(values)} kg.m^2 violate the triangle inequality '
            '(each must be at most the sum of the other two)')
    return float(ixx), float(iyy), float(izz)


def _urdf_arm(data: Mapping, name: str, source: str, base_dir: Optional[Path],
              time_step: float, gravity: float) -> ArmDescription:
    # Pinocchio parses the URDF, so joint order and limits are the ones the model will use.
    import pinocchio as pin

    raw = data['urdf']
    if not isinstance(raw, str) or not raw.strip():
        raise ArmFileError(source, 'urdf', f'must be a path to a URDF file, got {raw!r}')
    urdf_path = Path(raw).expanduser()
    if not urdf_path.is_absolute():
        urdf_path = (base_dir or Path.cwd()) / urdf_path
    try:
        text = urdf_path.read_text()
    except OSError as err:
        raise ArmFileError(source, 'urdf', f'cannot read {urdf_path} ({err.strerror})') from None
    try:
        model = pin.buildModelFromXML(text)
    except (RuntimeError, ValueError) as err:
        raise ArmFileError(source, 'urdf', f'{urdf_path} is not a valid URDF ({err})') from None
    if model.nq != model.nv or model.nv == 0:
        raise ArmFileError(source, 'urdf', f'{urdf_path}: only revolute and prismatic joints '
                                           f'are supported (nq={model.nq}, nv={model.nv})')
    joint_names = tuple(model.names[1:])
    limits = np.asarray(model.effortLimit, dtype=float)
    if 'effort_limits' in data:
        limits = np.asarray(
            _vector(data['effort_limits'], len(joint_names), source, 'effort_limits'))
    for i, limit in enumerate(limits):
        if not (math.isfinite(limit) and limit > 0.0):
            raise ArmFileError(source, 'effort_limits' if 'effort_limits' in data else 'urdf',
                               f'effort limit of {joint_names[i]} must be a finite number '
                               f'> 0 N.m, got {limit}')
    for i, inertia in enumerate(model.inertias[1:]):
        if not inertia.mass > 0.0:
            raise ArmFileError(source, 'urdf',
                               f'link moved by {joint_names[i]} has no mass ({inertia.mass})')
    problems = _Problems(source)
    moves = _moves(data, len(joint_names), source, problems,
                   np.asarray(model.lowerPositionLimit), np.asarray(model.upperPositionLimit))
    moves.update(_drive(data, len(joint_names), source, problems))
    problems.raise_any()
    return ArmDescription(name=name, source=source, urdf=text, joint_names=joint_names,
                          effort_limits=_frozen(limits), time_step=time_step,
                          gravity=gravity, urdf_path=str(urdf_path),
                          urdf_velocity_limits=_frozen(model.velocityLimit), **moves)


def _reject_unknown(data: Mapping, allowed: frozenset, source: str, key: str) -> None:
    unknown = [str(item) for item in data if item not in allowed]
    if unknown:
        where = ', '.join(f'{key}.{item}' if key else item for item in unknown)
        raise ArmFileError(source, where,
                           f'unknown key{"s" if len(unknown) > 1 else ""}; allowed here: '
                           f'{", ".join(sorted(allowed))}')


def _number(data: Mapping, item: str, source: str, key: str, default: Any = None,
            positive: bool = True) -> float:
    if item not in data:
        if default is None:
            raise ArmFileError(source, key, 'missing')
        return float(default)
    return _check_number(data[item], source, key, positive)


def _check_number(value: Any, source: str, key: str, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ArmFileError(source, key, f'must be a number, got {_kind(value)} {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ArmFileError(source, key, f'must be finite, got {value}')
    if positive and not value > 0.0:
        raise ArmFileError(source, key, f'must be > 0, got {value}')
    if not positive and value < 0.0:
        raise ArmFileError(source, key, f'must be >= 0, got {value}')
    return value


def _vector(raw: Any, size: int, source: str, key: str) -> Tuple[float, ...]:
    if not isinstance(raw, (list, tuple)) or len(raw) != size:
        raise ArmFileError(source, key, f'must be a list of {size} numbers, got {raw!r}')
    values = []
    for i, value in enumerate(raw):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ArmFileError(source, f'{key}[{i}]', f'must be a number, got {value!r}')
        if not math.isfinite(float(value)):
            raise ArmFileError(source, f'{key}[{i}]', f'must be finite, got {value}')
        values.append(float(value))
    return tuple(values)


def _name(data: Mapping, item: str, default: str, source: str, key: str) -> str:
    value = data.get(item, default)
    if not isinstance(value, str) or not value.strip() or any(c in value for c in '<>&"\' '):
        raise ArmFileError(source, f'{key}.{item}',
                           f'must be a plain name without spaces or quotes, got {value!r}')
    return value


def _kind(value: Any) -> str:
    return {dict: 'a mapping', list: 'a list', str: 'a string', type(None): 'nothing'}.get(
        type(value), type(value).__name__)


def _frozen(values: Sequence[float]) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.setflags(write=False)
    return array
