"""Write body inertias back into a URDF text: identified models and perturbed "true plants".

:class:`~.model.RobotModel` reduces a URDF to its actuated joints: each actuated joint j
carries ONE rigid body in Pinocchio, expressed in the joint frame (which is the frame of the
joint's child link in URDF), made of

- the child link itself,
- every link hanging below it through ``fixed`` joints (Pinocchio merges them when it parses
  the URDF),
- every link below a movable joint that is not actuated (``buildReducedModel`` locks it at its
  neutral position, 0, and merges the subtree), down to the next actuated joint.

:func:`urdf_with_inertials` writes given body inertias (one ``pinocchio.Inertia`` per actuated
joint, e.g. identified ones) so that loading the written URDF with the SAME ``joint_names``
gives exactly these bodies (to 1e-9, checked before returning):

- the child link's ``<inertial>`` is replaced (or added) with the body's mass, centre of mass
  ``<origin xyz=c rpy="0 0 0"/>`` and rotational inertia about the centre of mass;
- the ``<inertial>`` of the links merged through fixed joints is removed (its mass is in the
  child link now);
- the links below locked movable joints (e.g. the Panda's fingers) KEEP their inertials by
  default (``locked='auto'`` or ``'keep'``): another user may actuate those joints, and the
  observer locks them again. Their contribution, at the neutral position, is then subtracted
  from what the child link receives. If the remainder is not a physical body (mass <= 0 or a
  rotational inertia that is not positive semi-definite), ``'auto'`` removes those inertials
  too (they are lumped into the child link, as for fixed joints); ``'keep'`` raises;
  ``'lump'`` always removes them.

Everything else (kinematics, limits, names, comments, formatting, the XML declaration and the
robot name) is copied byte for byte: the inertial elements are spliced into the original
text at their positions (found with expat), not re-serialized.
"""

import xml.etree.ElementTree as ET
import xml.parsers.expat
from dataclasses import dataclass, field
from typing import Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import pinocchio as pin

from ...errors import ModelError, ParameterError
from .model import RobotModel

#: Ways to treat the links below locked movable joints (module docstring).
LOCKED_MODES = ('auto', 'keep', 'lump')
#: Largest allowed difference between a given and a re-loaded body parameter [SI units].
ROUND_TRIP_TOL = 1e-9


@dataclass
class _Link:
    """One top-level ``<link>``: its inertial in the link frame and where it sits in the text."""

    name: str
    inertia: pin.Inertia
    start: int = -1            # byte offset of '<link'
    open_end: int = -1         # byte offset just past the start tag's '>'
    empty: bool = False        # '<link .../>'
    close_start: int = -1      # byte offset of '</link>' (non-empty links)
    inertial: Optional[Tuple[int, int]] = None   # byte span of its '<inertial>' element
    children: List[str] = field(default_factory=list)   # joint names


@dataclass
class _Joint:
    """One top-level ``<joint>``: type, parent and child link, origin placement."""

    name: str
    type: str
    parent: str
    child: str
    origin: pin.SE3


def _floats(text: Optional[str], count: int, what: str) -> np.ndarray:
    """Parse ``count`` whitespace-separated numbers (zeros if ``text`` is None)."""
    if text is None:
        return np.zeros(count)
    try:
        values = np.array([float(x) for x in text.split()], dtype=float)
    except ValueError:
        raise ModelError(f'URDF: cannot read {what} {text!r}') from None
    if values.shape != (count,):
        raise ModelError(f'URDF: {what} {text!r} is not {count} numbers')
    return values


def _origin(element: Optional[ET.Element], what: str) -> pin.SE3:
    """Return the placement of an ``<origin xyz rpy>`` element (identity if absent)."""
    if element is None:
        return pin.SE3.Identity()
    xyz = _floats(element.get('xyz'), 3, f'{what} origin xyz')
    rpy = _floats(element.get('rpy'), 3, f'{what} origin rpy')
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), xyz)


def _inertial(link: ET.Element) -> pin.Inertia:
    """Return a link's ``<inertial>`` as a ``pinocchio.Inertia`` in the link frame (or zero)."""
    name = link.get('name')
    element = link.find('inertial')
    if element is None:
        return pin.Inertia.Zero()
    mass_el = element.find('mass')
    mass = float(mass_el.get('value', '0')) if mass_el is not None else 0.0
    tensor = np.zeros((3, 3))
    inertia_el = element.find('inertia')
    if inertia_el is not None:
        a = {k: float(inertia_el.get(k, '0'))
             for k in ('ixx', 'ixy', 'ixz', 'iyy', 'iyz', 'izz')}
        tensor = np.array([[a['ixx'], a['ixy'], a['ixz']],
                           [a['ixy'], a['iyy'], a['iyz']],
                           [a['ixz'], a['iyz'], a['izz']]])
    placement = _origin(element.find('origin'), f'link {name!r} inertial')
    local = pin.Inertia(mass, np.zeros(3), tensor)
    return placement.act(local)


def _start_tag_end(data: bytes, start: int) -> Tuple[int, bool]:
    """Return (offset just past the '>' of the tag starting at ``start``, whether '/>')."""
    quote = None
    i = start
    while i < len(data):
        c = data[i:i + 1]
        if quote is not None:
            if c == quote:
                quote = None
        elif c in (b'"', b"'"):
            quote = c
        elif c == b'>':
            return i + 1, data[i - 1:i] == b'/'
        i += 1
    raise ModelError('URDF: unterminated tag')


def _element_end(data: bytes, index: int, empty: bool) -> int:
    """Return the offset just past an element whose end event expat reported at ``index``."""
    if empty:
        return index
    close = data.index(b'>', index)
    return close + 1


class _Document:
    """The URDF's links and joints (ElementTree) and the byte offsets of the spliced parts."""

    def __init__(self, urdf_xml: str) -> None:
        self.data = urdf_xml.encode('utf-8')
        try:
            root = ET.fromstring(self.data, parser=ET.XMLParser(encoding='utf-8'))
        except ET.ParseError as exc:
            raise ModelError(f'URDF does not parse as XML: {exc}') from None
        if root.tag != 'robot':
            raise ModelError(f"URDF root element is <{root.tag}>, expected <robot>")
        self.links: Dict[str, _Link] = {}
        for element in root.findall('link'):
            self.links[element.get('name')] = _Link(element.get('name'), _inertial(element))
        self.joints: Dict[str, _Joint] = {}
        for element in root.findall('joint'):
            parent, child = element.find('parent'), element.find('child')
            if parent is None or child is None:
                raise ModelError(f"URDF joint {element.get('name')!r} lacks parent or child")
            joint = _Joint(element.get('name'), element.get('type', ''), parent.get('link'),
                           child.get('link'),
                           _origin(element.find('origin'), f"joint {element.get('name')!r}"))
            self.joints[joint.name] = joint
            if joint.parent in self.links:
                self.links[joint.parent].children.append(joint.name)
        self._locate()

    def _locate(self) -> None:
        """Find, with expat, the byte spans of each top-level link and its inertial."""
        parser = xml.parsers.expat.ParserCreate(encoding='utf-8')
        stack: List[str] = []
        current: List[Optional[_Link]] = [None]
        inertial_start = [-1]

        def start(tag, attrs):
            index = parser.CurrentByteIndex
            if len(stack) == 1 and tag == 'link':
                link = self.links.get(attrs.get('name'))
                if link is not None and link.start < 0:
                    link.start = index
                    link.open_end, link.empty = _start_tag_end(self.data, index)
                    current[0] = link
            elif len(stack) == 2 and tag == 'inertial' and current[0] is not None:
                inertial_start[0] = index
            stack.append(tag)

        def end(tag):
            stack.pop()
            index = parser.CurrentByteIndex
            link = current[0]
            if len(stack) == 2 and tag == 'inertial' and link is not None:
                _, empty = _start_tag_end(self.data, inertial_start[0])
                link.inertial = (inertial_start[0], _element_end(self.data, index, empty))
            elif len(stack) == 1 and tag == 'link' and link is not None:
                if not link.empty:
                    link.close_start = index
                current[0] = None

        parser.StartElementHandler = start
        parser.EndElementHandler = end
        try:
            parser.Parse(self.data, True)
        except xml.parsers.expat.ExpatError as exc:
            raise ModelError(f'URDF does not parse as XML: {exc}') from None


def _indent_of(data: bytes, offset: int) -> str:
    """Return the whitespace between the start of the line and ``offset``."""
    line_start = data.rfind(b'\n', 0, offset) + 1
    prefix = data[line_start:offset]
    return prefix.decode('utf-8') if prefix.strip() == b'' else ''


def _unit(data: bytes, link: '_Link') -> str:
    """Return one indentation step: the indentation of the top-level ``<link>`` line."""
    return _indent_of(data, link.start) or '  '


def _num(x: float) -> str:
    """Return the shortest text that reads back as exactly ``x`` (``-0`` written as 0)."""
    x = float(x)
    if x == 0.0:
        return '0'
    text = repr(x)
    return text[:-2] if text.endswith('.0') else text


def _inertial_xml(inertia: pin.Inertia, indent: str, unit: str, note: str) -> str:
    """Return an ``<inertial>`` element (COM origin, mass, inertia about the COM)."""
    c = inertia.lever
    rot = np.array(inertia.inertia)
    inner = indent + unit
    lines = ['<inertial>',
             f'{inner}<!-- {note} -->',
             f'{inner}<origin xyz="{_num(c[0])} {_num(c[1])} {_num(c[2])}" rpy="0 0 0"/>',
             f'{inner}<mass value="{_num(inertia.mass)}"/>',
             f'{inner}<inertia ixx="{_num(rot[0, 0])}" ixy="{_num(rot[0, 1])}" '
             f'ixz="{_num(rot[0, 2])}" iyy="{_num(rot[1, 1])}" iyz="{_num(rot[1, 2])}" '
             f'izz="{_num(rot[2, 2])}"/>',
             f'{indent}</inertial>']
    return '\n'.join(lines)


def _is_physical(inertia: pin.Inertia) -> bool:
    """Return whether a body has mass > 0 and a positive semi-definite inertia about its COM."""
    if not inertia.mass > 1e-12:
        return False
    rot = np.array(inertia.inertia)
    scale = max(np.trace(rot), 1e-300)
    return bool(np.linalg.eigvalsh(0.5 * (rot + rot.T)).min() >= -1e-12 * scale)


def _subtract(a: pin.Inertia, b: pin.Inertia) -> pin.Inertia:
    """Return ``a - b`` (the dynamic parameters are linear in the body, so subtract them)."""
    p = a.toDynamicParameters() - b.toDynamicParameters()
    if not p[0] > 0:
        return pin.Inertia(float(p[0]), np.zeros(3), np.zeros((3, 3)))
    return pin.Inertia.FromDynamicParameters(p)


def _check_inertias(model: RobotModel, inertias) -> List[pin.Inertia]:
    """Return the given inertias as a list in joint order (from a sequence or a name map)."""
    if isinstance(inertias, Mapping):
        missing = [j for j in model.joint_names if j not in inertias]
        if missing or len(inertias) != model.n:
            raise ParameterError('inertias', sorted(inertias),
                                 f'one pinocchio.Inertia per joint of {model.joint_names}')
        inertias = [inertias[j] for j in model.joint_names]
    inertias = list(inertias)
    if len(inertias) != model.n or not all(isinstance(i, pin.Inertia) for i in inertias):
        raise ParameterError('inertias', f'{len(inertias)} values',
                             f'{model.n} pinocchio.Inertia (one per actuated joint)')
    for j, inertia in zip(model.joint_names, inertias):
        if not np.all(np.isfinite(inertia.toDynamicParameters())):
            raise ParameterError(f'inertias[{j!r}]', inertia.toDynamicParameters().tolist(),
                                 'finite values')
    return [pin.Inertia(i) for i in inertias]


def urdf_with_inertials(urdf_xml: str, model: RobotModel,
                        inertias: Union[Sequence[pin.Inertia], Mapping[str, pin.Inertia]],
                        *, locked: str = 'auto', check: bool = True) -> str:
    """Return a copy of a URDF text whose actuated bodies have the given inertias.

    See the module docstring for what is written where.

    Args:
        urdf_xml: The URDF text the model was loaded from (``model.urdf_xml``).
        model: The reduced model: its ``joint_names`` say which bodies are written.
        inertias: One ``pinocchio.Inertia`` per actuated joint (a sequence in joint order or a
            mapping joint name -> inertia), each the WHOLE body of that joint (child link plus
            the merged links), expressed in the joint frame [kg, m, kg·m²].
        locked: ``'auto'``, ``'keep'`` or ``'lump'``: the links below locked movable joints
            (module docstring).
        check: Load the result with the model's joint names and frames and compare its
            bodies with ``inertias`` (raises ModelError on a difference above 1e-9).

    Returns:
        The new URDF text.

    Raises:
        ParameterError: On a wrong number of inertias, a non-finite value or an unknown
            ``locked`` mode.
        ModelError: If the text is not a URDF holding the model's joints, if ``locked='keep'``
            leaves a non-physical remainder, or if the round trip check fails.
    """
    if locked not in LOCKED_MODES:
        raise ParameterError('locked', locked, f'one of {list(LOCKED_MODES)}')
    inertias = _check_inertias(model, inertias)
    doc = _Document(urdf_xml)
    actuated = set(model.joint_names)
    edits: List[Tuple[int, int, str]] = []      # (start, end, replacement) in bytes
    for name, body in zip(model.joint_names, inertias):
        joint = doc.joints.get(name)
        if joint is None or joint.child not in doc.links:
            raise ModelError(f'URDF has no joint {name!r} with a child link')
        fixed, kept = _subtree(doc, joint.child, actuated)
        kept_inertia = pin.Inertia.Zero()
        for link_name, placement in kept:
            kept_inertia = kept_inertia + placement.act(doc.links[link_name].inertia)
        own = _subtract(body, kept_inertia) if kept else body
        lumped = [link for link, _ in fixed[1:]]
        if kept and locked != 'keep' and (locked == 'lump' or not _is_physical(own)):
            lumped += [link for link, _ in kept]
            own = body
            kept = []
        elif kept and not _is_physical(own):
            raise ModelError(
                f"joint {name!r}: the body minus the links below locked joints "
                f"({', '.join(link for link, _ in kept)}) is not physical (mass "
                f"{own.mass:g} kg); use locked='auto' or 'lump'")
        note = f'body of joint {name}'
        if lumped:
            note += f" (includes {', '.join(lumped)})"
        if kept:
            note += ('; the links below locked joints keep their own inertials ('
                     f"{', '.join(link for link, _ in kept)})")
        edits.append(_replace_inertial(doc, doc.links[joint.child], own, note))
        for link_name in lumped:
            span = doc.links[link_name].inertial
            if span is not None:
                edits.append(_removal(doc.data, *span))
    out = bytearray(doc.data)
    for start, end, text in sorted(edits, key=lambda e: e[0], reverse=True):
        out[start:end] = text.encode('utf-8')
    result = out.decode('utf-8')
    if check:
        _round_trip(result, model, inertias)
    return result


def _subtree(doc: _Document, root: str, actuated: set):
    """Return the links of the body rooted at link ``root``, with placements in its frame.

    Returns:
        ``(fixed, kept)``: ``fixed`` lists (link, placement) reached through fixed joints only
        (``root`` first); ``kept`` those below at least one locked movable joint. The walk
        stops at actuated joints.
    """
    fixed: List[Tuple[str, pin.SE3]] = []
    kept: List[Tuple[str, pin.SE3]] = []
    todo = [(root, pin.SE3.Identity(), False)]
    seen = set()
    while todo:
        link_name, placement, below_locked = todo.pop(0)
        if link_name in seen:
            raise ModelError(f'URDF link {link_name!r} is reached twice (not a tree)')
        seen.add(link_name)
        (kept if below_locked else fixed).append((link_name, placement))
        for joint_name in doc.links[link_name].children:
            joint = doc.joints[joint_name]
            if joint_name in actuated or joint.child not in doc.links:
                continue
            # A locked joint sits at its neutral position (0): its placement is its origin.
            todo.append((joint.child, placement * joint.origin,
                         below_locked or joint.type != 'fixed'))
    return fixed, kept


def _replace_inertial(doc: _Document, link: _Link, inertia: pin.Inertia,
                      note: str) -> Tuple[int, int, str]:
    """Return the edit that writes ``inertia`` as the link's inertial."""
    data = doc.data
    if link.inertial is not None:
        start, end = link.inertial
        indent = _indent_of(data, start)
        return start, end, _inertial_xml(inertia, indent, _unit(data, link), note)
    indent = _indent_of(data, link.start)
    unit = _unit(data, link)
    element = _inertial_xml(inertia, indent + unit, unit, note)
    if link.empty:
        tag = data[link.start:link.open_end].decode('utf-8')
        opening = tag[:-2].rstrip() + '>'
        return (link.start, link.open_end,
                f'{opening}\n{indent}{unit}{element}\n{indent}</link>')
    return link.open_end, link.open_end, f'\n{indent}{unit}{element}'


def _removal(data: bytes, start: int, end: int) -> Tuple[int, int, str]:
    """Return the edit that deletes ``data[start:end]`` (and its line, if it is alone there)."""
    line_start = data.rfind(b'\n', 0, start) + 1
    newline = data.find(b'\n', end)
    line_end = len(data) if newline < 0 else newline + 1
    if data[line_start:start].strip() == b'' and data[end:line_end].strip() == b'':
        return line_start, line_end, ''
    return start, end, ''


def body_inertias(model: RobotModel) -> List[pin.Inertia]:
    """Return copies of the model's body inertias, one per actuated joint (joint frames)."""
    return [pin.Inertia(model.pin_model.inertias[j]) for j in range(1, model.n + 1)]


def _round_trip(urdf_xml: str, model: RobotModel, inertias: List[pin.Inertia]) -> None:
    """Raise ModelError unless the text loads back with exactly ``inertias``."""
    other = RobotModel.from_urdf_xml(urdf_xml, model.joint_names, base_frame=model.base_frame,
                                     tool_frame=model.tool_frame, source='urdf_with_inertials')
    for name, given, loaded in zip(model.joint_names, inertias, body_inertias(other)):
        a, b = given.toDynamicParameters(), loaded.toDynamicParameters()
        worst = float(np.max(np.abs(a - b)))
        if not worst <= ROUND_TRIP_TOL * max(1.0, float(np.max(np.abs(a)))):
            raise ModelError(f'urdf_with_inertials: the written body of joint {name!r} loads '
                             f'back {worst:.3g} away from the given one (a URDF feature this '
                             'writer does not handle)')
