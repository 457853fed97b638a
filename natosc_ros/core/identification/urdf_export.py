"""
The identified URDF: the arm's own URDF with the identified link parameters as its inertials.

Pinocchio gives one body per moving joint: the joint's child link plus every link fixed to it
(through any number of fixed joints), all in the joint frame, which is the child link's frame.
The identified parameters are those of that merged body, so the export writes the whole body
into the child link's ``<inertial>`` (centre of mass in the joint frame, no rotation, the full
inertia tensor about the centre of mass) and a zero inertial into every link fixed to it. A
URDF reader that merges fixed links (Pinocchio) and one that keeps them apart (pybullet) then
both see exactly the identified body. The base, and any link fixed to it, stays as it was.

Only the ``<inertial>`` elements change: each is edited with ElementTree and written back in
place of its own text, so the rest of the file (comments, layout, meshes) stays byte for byte.
"""

import copy
from dataclasses import dataclass
import re
from typing import Dict, List, Optional, Sequence, Tuple
import xml.etree.ElementTree as ET
from xml.parsers import expat

import numpy as np

from ..dynamics.arm import ArmDescription
from ..exceptions import NatoscError

_DECLARATION = re.compile(rb'\s*<\?xml\b.*?\?>', re.DOTALL)
_START_TAG = re.compile(rb'<[^\s/>]+(?:\s+[^\s=/>]+\s*=\s*(?:"[^"]*"|\'[^\']*\'))*\s*(/?)>')
_INERTIA_KEYS = ('ixx', 'ixy', 'ixz', 'iyy', 'iyz', 'izz')


def identified_urdf(arm: ArmDescription, theta: np.ndarray) -> str:
    """
    Write the arm's URDF with the identified inertials.

    The child link of each moving joint gets the whole identified body: its mass [kg], its
    centre of mass in the joint frame as the inertial origin (rpy 0) [m] and its full inertia
    tensor about the centre of mass [kg.m^2]. Every link fixed to that link gets a zero
    inertial, so a reader that merges fixed links finds exactly ``theta``. Links before the
    first moving joint and everything outside the changed inertials are kept as they are; a
    comment at the top names the arm. Relative mesh file names still resolve against the
    original URDF's folder.

    :param arm: The arm the parameters were identified on.
    :param theta: Model parameters, 11 per joint, as
        :func:`natosc_ros.core.dynamics.model.link_parameters` orders them: 10 per link [kg],
        [kg.m], [kg.m^2] about each joint frame's origin, then the joints' armatures, which
        a URDF cannot hold (``identified.yaml``'s ``joints`` section has them).
    :return: URDF text.
    :raises NatoscError: If theta has the wrong size, a value is not finite or a mass is not
        positive, or the URDF does not match the arm's joints.
    """
    theta = _checked(arm, theta)
    source = arm.urdf.encode('utf-8')
    root, spans = _parse(arm, source)
    links = {}
    for link in root.findall('link'):
        links.setdefault(link.get('name'), link)
    edits = [_comment_edit(arm, source)]
    for k, (child, merged) in enumerate(_bodies(arm, root, links)):
        com, mass, inertia = _body_inertial(theta[10 * k:10 * (k + 1)])
        edits.append(_inertial_edit(source, spans[child], links[child], com, mass, inertia))
        for name in merged:
            edits.append(_inertial_edit(source, spans[name], links[name], np.zeros(3), 0.0,
                                        np.zeros(6)))
    text = source
    for start, end, replacement in sorted(edits, key=lambda edit: edit[0], reverse=True):
        text = text[:start] + replacement + text[end:]
    return text.decode('utf-8')


def _checked(arm: ArmDescription, theta: np.ndarray) -> np.ndarray:
    try:
        theta = np.array(theta, dtype=float)
    except (TypeError, ValueError):
        raise NatoscError(f'identified parameters of {arm.name}: expected numbers, got '
                          f'{theta!r}') from None
    expected = 11 * arm.dof
    if theta.shape != (expected,):
        raise NatoscError(f'identified parameters of {arm.name}: expected {expected} values '
                          f'(10 per link, then an armature per joint), got shape '
                          f'{theta.shape}')
    for k, joint in enumerate(arm.joint_names):
        pi = theta[10 * k:10 * (k + 1)]
        if not np.all(np.isfinite(pi)):
            raise NatoscError(f'identified parameters of {joint}: every value must be finite, '
                              f'got {pi.tolist()}')
        if not pi[0] > 0.0:
            raise NatoscError(f'identified parameters of {joint}: the mass must be > 0 kg, '
                              f'got {pi[0]!r}')
    return theta


@dataclass
class _Span:
    """Where an element is in the source: [start, end) bytes; ``opened`` ends its start tag."""

    start: int
    opened: int
    empty: bool
    end: int = -1


@dataclass
class _LinkSpans:
    """A link's element and its first ``<inertial>`` in the source."""

    link: _Span
    inertial: Optional[_Span] = None


def _parse(arm: ArmDescription, source: bytes) -> Tuple[ET.Element, Dict[str, _LinkSpans]]:
    """Parse twice: ElementTree for the tree, expat for where each link is in the text."""
    try:
        parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True), encoding='utf-8')
        parser.feed(source)
        root = parser.close()
    except ET.ParseError as err:
        raise NatoscError(f'{arm.source}: the URDF is not valid XML ({err})') from None
    spans: Dict[str, _LinkSpans] = {}
    # ElementTree keeps no source positions; expat's byte index gives them.
    scanner = expat.ParserCreate(encoding='UTF-8')
    stack: List[Tuple[str, Optional[_Span]]] = []
    current: List[Optional[_LinkSpans]] = [None]

    def start(tag, attributes):
        begin = scanner.CurrentByteIndex
        match = _START_TAG.match(source, begin)
        span = _Span(begin, match.end(), bool(match.group(1)))
        depth = len(stack)
        name = attributes.get('name')
        if depth == 1 and tag == 'link' and name not in spans:
            spans[name] = current[0] = _LinkSpans(span)
        elif depth == 2 and tag == 'inertial' and current[0] is not None \
                and current[0].inertial is None:
            current[0].inertial = span
        else:
            span = None
        stack.append((tag, span))

    def end(tag):
        _, span = stack.pop()
        if span is not None:
            index = scanner.CurrentByteIndex
            span.end = span.opened if span.empty else source.index(b'>', index) + 1
        if len(stack) == 1:
            current[0] = None

    scanner.StartElementHandler = start
    scanner.EndElementHandler = end
    scanner.Parse(source, True)
    return root, spans


def _bodies(arm: ArmDescription, root: ET.Element,
            links: Dict[str, ET.Element]) -> List[Tuple[str, List[str]]]:
    """For each moving joint in the arm's order: its child link and the links fixed to it."""
    joints = {}
    fixed_children: Dict[str, List[str]] = {}
    for joint in root.findall('joint'):
        joints.setdefault(joint.get('name'), joint)
        if joint.get('type') == 'fixed':
            fixed_children.setdefault(_link_of(joint, 'parent'), []).append(
                _link_of(joint, 'child'))
    bodies = []
    for name in arm.joint_names:
        joint = joints.get(name)
        if joint is None or joint.get('type') == 'fixed':
            raise NatoscError(f'{arm.source}: the URDF has no moving joint {name!r}')
        child = _link_of(joint, 'child')
        merged, todo = [], list(fixed_children.get(child, []))
        while todo:
            link = todo.pop(0)
            merged.append(link)
            todo.extend(fixed_children.get(link, []))
        for link in [child] + merged:
            if link not in links:
                raise NatoscError(f'{arm.source}: the URDF has no link {link!r}')
        bodies.append((child, merged))
    return bodies


def _link_of(joint: ET.Element, role: str) -> Optional[str]:
    element = joint.find(role)
    return None if element is None else element.get('link')


def _body_inertial(pi: np.ndarray) -> Tuple[np.ndarray, float, np.ndarray]:
    """Give one link's mass [kg], centre of mass [m] and inertia about it [kg.m^2]."""
    mass = float(pi[0])
    com = pi[1:4] / mass
    ixx, ixy, iyy, ixz, iyz, izz = pi[4:10]
    about_origin = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    about_com = about_origin - mass * (com @ com * np.eye(3) - np.outer(com, com))
    return com, mass, about_com[np.triu_indices(3)]


def _inertial_edit(source: bytes, spans: _LinkSpans, link: ET.Element, com: np.ndarray,
                   mass: float, inertia: Sequence[float]) -> Tuple[int, int, bytes]:
    """Give the (start, end, replacement) that writes a link's new inertial into the source."""
    inertial = link.find('inertial')
    if inertial is not None and spans.inertial is not None \
            and inertial.find('*') is not None:
        # Edited in place, so its child order, attribute order and layout survive.
        element = copy.deepcopy(inertial)
        element.tail = None
        _set_values(element, com, mass, inertia)
        span = spans.inertial
        return span.start, span.end, _written(element, source[span.start:span.end])
    if spans.inertial is not None:
        # An empty <inertial/>: a new one takes its place.
        span = spans.inertial
        element = _new_inertial(_indent(source, span.start), _step(source, spans.link))
        _set_values(element, com, mass, inertia)
        return span.start, span.end, _written(element, source)
    span = spans.link
    step = _step(source, span)
    # A new inertial goes last in the link, one step in from the link's closing line.
    closing = span.start if span.empty else source.rindex(b'</', span.start, span.end)
    indent = _indent(source, closing)
    inner = None if indent is None else indent + step
    element = _new_inertial(inner, step)
    _set_values(element, com, mass, inertia)
    written = _written(element, source)
    if inner is not None:
        written = b'\n' + inner.encode() + written + b'\n' + indent.encode()
    if span.empty:
        opening = re.sub(rb'\s*/>$', b'>', source[span.start:span.opened])
        return span.start, span.end, opening + written + b'</link>'
    # The text before the closing tag already ends in its newline and indentation.
    line_start = closing - len(indent.encode()) - 1 if indent is not None else closing
    return line_start, closing, written


def _new_inertial(indent: Optional[str], step: str) -> ET.Element:
    element = ET.Element('inertial')
    children = [ET.SubElement(element, tag) for tag in ('origin', 'mass', 'inertia')]
    if indent is not None:
        element.text = '\n' + indent + step
        for child in children:
            child.tail = element.text
        children[-1].tail = '\n' + indent
    return element


def _set_values(inertial: ET.Element, com: np.ndarray, mass: float,
                inertia: Sequence[float]) -> None:
    for tag in ('origin', 'mass', 'inertia'):
        if inertial.find(tag) is None:
            _append_like_siblings(inertial, ET.Element(tag))
    origin = inertial.find('origin')
    origin.set('xyz', _numbers(com))
    origin.set('rpy', _numbers(np.zeros(3)))
    inertial.find('mass').set('value', _numbers([mass]))
    tensor = inertial.find('inertia')
    for key, value in zip(_INERTIA_KEYS, inertia):
        tensor.set(key, _numbers([value]))


def _append_like_siblings(parent: ET.Element, element: ET.Element) -> None:
    last = parent[-1]
    element.tail, last.tail = last.tail, parent.text
    parent.append(element)


def _written(element: ET.Element, style_of: bytes) -> bytes:
    text = ET.tostring(element, encoding='unicode')
    has_comment = any(item.tag is ET.Comment for item in element.iter())
    # ElementTree closes empty elements with ' />'; follow the file if it uses '/>'.
    if not has_comment and style_of.count(b' />') * 2 < style_of.count(b'/>'):
        text = text.replace(' />', '/>')
    return text.encode('utf-8')


def _numbers(values: Sequence[float]) -> str:
    # Adding 0.0 turns -0.0 into 0.0.
    return ' '.join(repr(float(value) + 0.0) for value in values)


def _indent(source: bytes, index: int) -> Optional[str]:
    """Give the whitespace that starts the line of ``index``, None if not on a line of its own."""
    line_start = source.rfind(b'\n', 0, index) + 1
    before = source[line_start:index]
    if before.strip():
        return None
    return before.decode()


def _step(source: bytes, link: _Span) -> str:
    """Give one level of indentation: the link's own indentation, else two spaces."""
    indent = _indent(source, link.start)
    return indent if indent else '  '


def _comment_edit(arm: ArmDescription, source: bytes) -> Tuple[int, int, bytes]:
    path = arm.urdf_path or arm.source
    text = (f' Inertials identified by natosc_ros for the arm {arm.name} ({path}): the child '
            'link of each moving joint holds its whole identified body, the links fixed to it '
            'hold zero. ')
    # '--' may not appear inside an XML comment.
    comment = ('<!--' + re.sub(r'-(?=-)', '- ', text) + '-->').encode('utf-8')
    declaration = _DECLARATION.match(source)
    if declaration is None:
        return 0, 0, comment + b'\n'
    return declaration.end(), declaration.end(), b'\n' + comment
