#!/usr/bin/env python3
"""Write the Almega 16 robot descriptions from one table of dimensions and masses.

Two files are produced next to this script, so that they cannot drift apart:

* ``almega16.urdf``: the six-axis arm (joints ``joint_1`` ... ``joint_6``, all revolute);
* ``almega16_3axis.urdf``: the paper's research model, axes 1-3 revolute and the wrist joints
  ``joint_4`` ... ``joint_6`` turned ``fixed`` at zero, the wrist links kept (Pinocchio merges
  them, so their masses lump onto ``link_3``). It is the six-axis model with joints 4-6 locked
  at 0, by construction.

Source: Vo Thu Ha, "Using the finite-time disturbance observer (FTO) for robotic manipulator
Almega 16", 2021, section 2. The paper gives the ranges of axes 1-3, four lengths and the seven
masses; everything else here (shapes, inertias, wrist geometry, wrist ranges, effort and
velocity limits) is an estimate, and each such value says so in the generated XML comments.

Usage::

    python3 urdf/generate_almega16.py          # rewrite both files
    python3 urdf/generate_almega16.py --check  # exit 1 if a committed file is out of date

Plain Python (standard library only); the tests compare the committed files with
:func:`render` output.
"""

import argparse
import math
import sys
import textwrap
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: Standard gravity used for the torque figures quoted in the comments (m/s^2).
GRAVITY = 9.81

# ---------------------------------------------------------------------------------------------
# Paper data (section 2). Lengths in m, masses in kg.
# ---------------------------------------------------------------------------------------------

#: "Center tops from top to bottom: 28cm": height of axis 2 above the axis-1 base plate.
H_AXIS2 = 0.28
#: "Center line of axis I to the center of the cylinder: 35cm": axis 1 to axis 2, horizontal.
A_SHOULDER = 0.35
#: "The length between the center of the axis I and II is 65cm": axis 2 to axis 3.
L_UPPER_ARM = 0.65
#: "The length between the two centers ... is 47cm" (third joint): axis 3 to wrist centre.
L_FOREARM = 0.47

#: m0 ... m6 of the paper: base_link (fixed), link_1 ... link_6. Sum 250 kg ("total weight").
MASSES = {
    'base_link': 100.0,
    'link_1': 67.0,
    'link_2': 52.0,
    'link_3': 16.0,
    'link_4': 10.0,
    'link_5': 4.0,
    'link_6': 1.0,
}

# ---------------------------------------------------------------------------------------------
# Estimates (not in the paper).
# ---------------------------------------------------------------------------------------------

#: Axis 3 to axis 4 bearing (start of the forearm tube) along the forearm, m. Estimate.
X_JOINT4 = 0.15
#: Wrist centre (axes 4, 5, 6 intersect) to the axis-6 flange bearing, m. Estimate.
X_JOINT6 = 0.08
#: Thickness of the flange plate: axis-6 bearing to the flange face (tool0), m. Estimate.
X_FLANGE = 0.02

#: Worst-case |gravity torque| of the six-axis model over the joint ranges (no payload), N m,
#: computed once with Pinocchio (grid plus local search); quoted in the effort comments.
#: test/core/test_urdf.py re-computes them on a grid and checks these figures and the margins.
WORST_GRAVITY = {
    'joint_1': 0.0,
    'joint_2': 404.7,
    'joint_3': 55.3,
    'joint_4': 0.88,
    'joint_5': 0.88,
    'joint_6': 0.0,
}

#: Largest joint_1 inertia M[0, 0] of the six-axis model over the ranges, kg m^2 (Pinocchio,
#: at q2 = 83 deg, q3 = -45 deg); quoted in the joint_1 effort basis, checked by the tests.
M11_MAX = 70.4

HALF_PI = math.pi / 2.0

# Link shapes: the inertia is that of the solid primitive with the link's mass, centre of mass
# at the primitive's centre; the same primitive is the visual and the collision geometry.
# kind 'cylinder': dims = (radius, length, axis letter); kind 'box': dims = (sx, sy, sz).
# 'centre' is in the link frame (= the frame of the joint that moves the link).
LINKS = [
    {
        'name': 'base_link',
        'kind': 'cylinder', 'dims': (0.25, 0.12, 'z'), 'centre': (0.0, 0.0, 0.06),
        'what': 'fixed base with the axis-1 drive: cylinder on the floor, 0 to 0.12 m',
        'material': 'almega_grey',
    },
    {
        'name': 'link_1',
        'kind': 'box', 'dims': (0.60, 0.30, 0.20), 'centre': (0.15, 0.0, 0.22),
        'what': 'rotating turret carrying axis 2: box from x = -0.15 to 0.45 m '
                '(axis 2 at x = 0.35 m), z = 0.12 to 0.32 m',
        'material': 'almega_white',
    },
    {
        'name': 'link_2',
        'kind': 'cylinder', 'dims': (0.09, L_UPPER_ARM, 'z'),
        'centre': (0.0, 0.0, L_UPPER_ARM / 2.0),
        'what': 'upper arm: cylinder from axis 2 to axis 3',
        'material': 'almega_white',
    },
    {
        'name': 'link_3',
        'kind': 'box', 'dims': (0.25, 0.20, 0.20), 'centre': (0.025, 0.0, 0.0),
        'what': 'elbow housing with the axis-4 drive: box from x = -0.10 to 0.15 m '
                'around axis 3',
        'material': 'almega_white',
    },
    {
        'name': 'link_4',
        'kind': 'cylinder', 'dims': (0.06, 0.26, 'x'), 'centre': (0.13, 0.0, 0.0),
        'what': 'forearm tube: cylinder along axis 4 from the axis-4 bearing, ending 0.06 m '
                'before the wrist centre',
        'material': 'almega_white',
    },
    {
        'name': 'link_5',
        'kind': 'cylinder', 'dims': (0.06, 0.12, 'y'), 'centre': (0.0, 0.0, 0.0),
        'what': 'wrist housing: cylinder along axis 5 centred on the wrist centre',
        'material': 'almega_white',
    },
    {
        'name': 'link_6',
        'kind': 'cylinder', 'dims': (0.045, X_FLANGE, 'x'), 'centre': (X_FLANGE / 2.0, 0.0, 0.0),
        'what': 'tool flange: steel disc along axis 6 (1 kg at r = 0.045 m, t = 0.02 m is '
                'about 7 900 kg/m^3)',
        'material': 'almega_grey',
    },
]

# Joints. Limits: lower/upper in degrees (converted on output), effort N m, velocity deg/s.
JOINTS = [
    {
        'name': 'joint_1', 'parent': 'base_link', 'child': 'link_1',
        'xyz': (0.0, 0.0, 0.0), 'axis': (0, 0, 1),
        'lower': -135.0, 'upper': 135.0, 'effort': 1000.0, 'velocity': 180.0,
        'range_basis': 'paper: +/-135 deg',
        'effort_basis': 'estimate. No gravity torque (vertical axis); sized to accelerate '
                        'the largest axis-1 inertia of the arm ({m11:.1f} kg m^2, arm reaching '
                        'forward) at {acc:.0f} rad/s^2',
    },
    {
        'name': 'joint_2', 'parent': 'link_1', 'child': 'link_2',
        'xyz': (A_SHOULDER, 0.0, H_AXIS2), 'axis': (0, 1, 0),
        'lower': -135.0, 'upper': 135.0, 'effort': 1200.0, 'velocity': 180.0,
        'range_basis': 'paper: +/-135 deg',
        'effort_basis': 'estimate. Worst-case gravity torque over the joint ranges is '
                        '{g:.1f} N m (Pinocchio, no payload, at q2 = -95.5 deg, q3 = -45 deg: '
                        'arm reaching back, forearm raised); limit = {ratio:.1f} x that, '
                        'leaving room for acceleration and a payload',
    },
    {
        'name': 'joint_3', 'parent': 'link_2', 'child': 'link_3',
        'xyz': (0.0, 0.0, L_UPPER_ARM), 'axis': (0, 1, 0),
        'lower': -45.0, 'upper': 90.0, 'effort': 200.0, 'velocity': 180.0,
        'range_basis': 'paper: -45 ... +90 deg (positive lowers the forearm); the stretched '
                       'elbow singularity (q3 = -90 deg) lies outside this range',
        'effort_basis': 'estimate. Worst-case gravity torque over the joint ranges is '
                        '{g:.1f} N m (Pinocchio, no payload, forearm horizontal); limit = '
                        '{ratio:.1f} x that, leaving room for acceleration and a payload',
    },
    {
        'name': 'joint_4', 'parent': 'link_3', 'child': 'link_4',
        'xyz': (X_JOINT4, 0.0, 0.0), 'axis': (1, 0, 0),
        'lower': -170.0, 'upper': 170.0, 'effort': 50.0, 'velocity': 360.0,
        'range_basis': 'estimate, typical of wrist axis 4 of arms of this class',
        'effort_basis': 'estimate: allowable wrist moments of 6-16 kg payload arms of this '
                        'class are about 10-50 N m; own worst-case gravity torque {g:.2f} N m',
    },
    {
        'name': 'joint_5', 'parent': 'link_4', 'child': 'link_5',
        'xyz': (L_FOREARM - X_JOINT4, 0.0, 0.0), 'axis': (0, 1, 0),
        'lower': -50.0, 'upper': 230.0, 'effort': 50.0, 'velocity': 360.0,
        'range_basis': 'estimate, class value of welding-robot wrist axis 5 (positive tilts '
                       'the flange down)',
        'effort_basis': 'estimate: allowable wrist moments of 6-16 kg payload arms of this '
                        'class are about 10-50 N m; own worst-case gravity torque {g:.2f} N m',
    },
    {
        'name': 'joint_6', 'parent': 'link_5', 'child': 'link_6',
        'xyz': (X_JOINT6, 0.0, 0.0), 'axis': (1, 0, 0),
        'lower': -360.0, 'upper': 360.0, 'effort': 25.0, 'velocity': 600.0,
        'range_basis': 'estimate: +/-360 deg, modelled as revolute with limits',
        'effort_basis': 'estimate: about half the axis-4/5 rating, as usual for the flange '
                        'axis; own gravity torque {g:.2f} N m (flange mass on the axis)',
    },
]

#: Velocity limit basis, shared by all joints.
VELOCITY_BASIS = ('estimate: typical maximum joint speeds of industrial arms of this size '
                  'class (about 150-200 deg/s main axes, 360-600 deg/s wrist)')


def fmt(value: float) -> str:
    """Format a number for the XML: 15 significant digits, ``-0`` normalised to ``0``.

    15 digits drop float noise such as ``0.31999999999999995`` (0.47 - 0.15) while keeping
    every value within 1e-15 relative of the table.
    """
    value = float(value)
    return '0' if value == 0.0 else f'{value:.15g}'


def comment(text: str, indent: str) -> list:
    """Return an XML comment holding ``text``, wrapped to 99 columns."""
    if '--' in text:
        raise ValueError(f'"--" is not allowed in an XML comment: {text!r}')
    body = textwrap.wrap(text, width=99 - len(indent) - 5)
    lines = [f'{indent}<!-- {body[0]}']
    lines += [f'{indent}     {line}' for line in body[1:]]
    lines[-1] += ' -->'
    return lines


def vec(values) -> str:
    """Format a 3-vector as a space-separated string."""
    return ' '.join(fmt(v) for v in values)


def inertia_of(link: dict) -> tuple:
    """Return ``(ixx, iyy, izz, comment)`` of a link's solid primitive about its centre."""
    mass = MASSES[link['name']]
    if link['kind'] == 'cylinder':
        radius, length, axis = link['dims']
        along = mass * radius ** 2 / 2.0
        across = mass * (3.0 * radius ** 2 + length ** 2) / 12.0
        moments = {k: (along if k == axis else across) for k in 'xyz'}
        others = ' = '.join(f'i{k}{k}' for k in 'xyz' if k != axis)
        comment = (f'solid cylinder, m = {fmt(mass)} kg, r = {fmt(radius)} m, '
                   f'L = {fmt(length)} m, axis along {axis}: '
                   f'i{axis}{axis} = m r^2 / 2 = {along:.6g}; '
                   f'{others} = m (3 r^2 + L^2) / 12 = {across:.6g} kg m^2')
    else:
        sx, sy, sz = link['dims']
        moments = {
            'x': mass * (sy ** 2 + sz ** 2) / 12.0,
            'y': mass * (sx ** 2 + sz ** 2) / 12.0,
            'z': mass * (sx ** 2 + sy ** 2) / 12.0,
        }
        comment = (f'solid box, m = {fmt(mass)} kg, a x b x c = {fmt(sx)} x {fmt(sy)} x '
                   f'{fmt(sz)} m (along x, y, z): ixx = m (b^2 + c^2) / 12 = '
                   f"{moments['x']:.6g}; iyy = m (a^2 + c^2) / 12 = {moments['y']:.6g}; "
                   f"izz = m (a^2 + b^2) / 12 = {moments['z']:.6g} kg m^2")
    return moments['x'], moments['y'], moments['z'], comment


def volume_of(link: dict) -> float:
    """Return the volume of a link's primitive (m^3)."""
    if link['kind'] == 'cylinder':
        radius, length, _ = link['dims']
        return math.pi * radius ** 2 * length
    sx, sy, sz = link['dims']
    return sx * sy * sz


def geometry_xml(link: dict, indent: str) -> list:
    """Return the ``<origin>`` and ``<geometry>`` lines shared by visual and collision."""
    if link['kind'] == 'cylinder':
        radius, length, axis = link['dims']
        # URDF cylinders lie along z; turn them onto x or y.
        rpy = {'x': (0.0, HALF_PI, 0.0), 'y': (HALF_PI, 0.0, 0.0), 'z': (0.0, 0.0, 0.0)}[axis]
        shape = f'<cylinder radius="{fmt(radius)}" length="{fmt(length)}"/>'
    else:
        rpy = (0.0, 0.0, 0.0)
        shape = f'<box size="{vec(link["dims"])}"/>'
    return [
        f'{indent}<origin xyz="{vec(link["centre"])}" rpy="{vec(rpy)}"/>',
        f'{indent}<geometry>',
        f'{indent}  {shape}',
        f'{indent}</geometry>',
    ]


def link_xml(link: dict) -> list:
    """Return the XML lines of one link (inertial, visual, collision)."""
    ixx, iyy, izz, formula = inertia_of(link)
    mass = MASSES[link['name']]
    lines = comment(f'{link["name"]}: {link["what"]}.', '  ')
    lines += [
        f'  <link name="{link["name"]}">',
        '    <inertial>',
        f'      <origin xyz="{vec(link["centre"])}" rpy="0 0 0"/>',
        f'      <mass value="{fmt(mass)}"/>',
    ]
    lines += comment(f'{formula}. Centre of mass at the shape centre.', '      ')
    lines += [
        f'      <inertia ixx="{fmt(ixx)}" ixy="0" ixz="0" iyy="{fmt(iyy)}" iyz="0" '
        f'izz="{fmt(izz)}"/>',
        '    </inertial>',
        '    <visual>',
    ]
    lines += geometry_xml(link, '      ')
    lines += [
        f'      <material name="{link["material"]}"/>',
        '    </visual>',
        '    <collision>',
    ]
    lines += geometry_xml(link, '      ')
    lines += [
        '    </collision>',
        '  </link>',
    ]
    return lines


def joint_xml(joint: dict, locked: bool) -> list:
    """Return the XML lines of one joint; ``locked`` writes it as ``fixed`` at zero."""
    name = joint['name']
    g = WORST_GRAVITY[name]
    effort_basis = joint['effort_basis'].format(
        g=g, m11=M11_MAX, acc=joint['effort'] / M11_MAX,
        ratio=joint['effort'] / g if g else math.inf)
    lines = []
    if locked:
        lines += comment(f'{name}: wrist axis locked at 0 (paper research model: axes 1-3 '
                         'only). Same origin as in almega16.urdf.', '  ')
        joint_type = 'fixed'
    else:
        lines += comment(f'{name}: range {fmt(joint["lower"])} ... {fmt(joint["upper"])} deg, '
                         f'{joint["range_basis"]}.', '  ')
        lines += comment(f'{name}: effort {fmt(joint["effort"])} N m, {effort_basis}.', '  ')
        lines += comment(f'{name}: velocity {fmt(joint["velocity"])} deg/s, '
                         f'{VELOCITY_BASIS}.', '  ')
        joint_type = 'revolute'
    lines += [
        f'  <joint name="{name}" type="{joint_type}">',
        f'    <parent link="{joint["parent"]}"/>',
        f'    <child link="{joint["child"]}"/>',
        f'    <origin xyz="{vec(joint["xyz"])}" rpy="0 0 0"/>',
    ]
    if not locked:
        lower = math.radians(joint['lower'])
        upper = math.radians(joint['upper'])
        velocity = math.radians(joint['velocity'])
        lines += [
            f'    <axis xyz="{vec(joint["axis"])}"/>',
            f'    <limit lower="{fmt(lower)}" upper="{fmt(upper)}" '
            f'effort="{fmt(joint["effort"])}" velocity="{fmt(velocity)}"/>',
        ]
    lines.append('  </joint>')
    return lines


def header(three_axis: bool) -> list:
    """Return the leading comment block of a generated file."""
    total = sum(MASSES.values())
    volume = sum(volume_of(link) for link in LINKS)
    if three_axis:
        title = ('Almega 16 (OTC Daihen), three-axis research model of the paper: joint_1 ... '
                 'joint_3 revolute; joint_4 ... joint_6 fixed at 0, wrist links kept so that '
                 'their masses lump onto link_3. Dynamically identical to almega16.urdf with '
                 'joints 4-6 locked at 0.')
    else:
        title = 'Almega 16 (OTC Daihen), six-axis vertical articulated welding arm.'
    return [
        '<?xml version="1.0"?>',
        '<!-- GENERATED by urdf/generate_almega16.py from one table; do not edit by hand. -->',
        *comment(title, ''),
        '<!-- Source: Vo Thu Ha, "Using the finite-time disturbance observer (FTO) for robotic',
        '     manipulator Almega 16" (2021), section 2: ranges of axes 1-3, four lengths and',
        '     the masses m0 ... m6. Everything else is an estimate and is marked as such. -->',
        '<!-- Reading of the paper\'s dimensions (m):',
        f'     {fmt(H_AXIS2)}  "center tops from top to bottom": height of axis 2 above the '
        'axis-1',
        '           base plate (the mounting plane, base_link origin, where joint_1 sits);',
        f'     {fmt(A_SHOULDER)}  "center line of axis I to the center of the cylinder": '
        'horizontal',
        '           offset of axis 2 from axis 1 (forward, +x at q1 = 0);',
        f'     {fmt(L_UPPER_ARM)}  axis 2 to axis 3, upper arm (vertical at q = 0);',
        f'     {fmt(L_FOREARM)}  axis 3 to the wrist centre (axes 4, 5, 6 intersect), forearm',
        '           (horizontal, forward at q = 0). The paper gives no elbow offset: the forearm',
        '           axis (axis 4) passes through axis 3.',
        f'     Wrist (estimate): axis-4 bearing {fmt(X_JOINT4)} m past axis 3; flange bearing '
        f'(joint_6)',
        f'     {fmt(X_JOINT6)} m past the wrist centre; flange face (tool0) {fmt(X_FLANGE)} m '
        'further. -->',
        '<!-- Conventions (ROS-Industrial): base_link is the root on the mounting plane, z up,',
        '     x forward; joint_1 about z; joint_2 and joint_3 about y (positive joint_2 tilts the',
        '     upper arm forward, positive joint_3 lowers the forearm); joint_4 about the forearm',
        '     axis (x), joint_5 about y, joint_6 about the flange axis (x); tool0 at the flange',
        '     face with z out of the flange; base coincides with base_link. Zero configuration:',
        '     upper arm vertical, forearm horizontal pointing forward (industrial home). -->',
        f'<!-- Masses (paper): m0 ... m6 = '
        f'{", ".join(fmt(m) for m in MASSES.values())} kg, total {fmt(total)} kg',
        '     (base_link is fixed: Pinocchio puts its mass on the universe body). Shapes are',
        f'     solid primitives (estimate); their total volume is {volume:.4f} m^3 (the paper',
        '     quotes V = 0.12035 m^3 for the whole robot). Effort and velocity limits are',
        '     estimates, not manufacturer data; worst-case gravity torques quoted below are for',
        '     the six-axis model without payload, g = 9.81 m/s^2. -->',
    ]


def render(three_axis: bool = False) -> str:
    """Return the URDF text of the six-axis model, or of the three-axis model if asked."""
    name = 'almega16_3axis' if three_axis else 'almega16'
    lines = header(three_axis)
    lines += [
        f'<robot name="{name}">',
        '  <material name="almega_white">',
        '    <color rgba="0.92 0.92 0.9 1"/>',
        '  </material>',
        '  <material name="almega_grey">',
        '    <color rgba="0.35 0.37 0.4 1"/>',
        '  </material>',
        '',
    ]
    links = {link['name']: link for link in LINKS}
    lines += link_xml(links['base_link'])
    lines += [
        '',
        '  <!-- base: ROS-Industrial frame of the controller base coordinates, here equal to',
        '       base_link. -->',
        '  <link name="base"/>',
        '  <joint name="base_link-base" type="fixed">',
        '    <parent link="base_link"/>',
        '    <child link="base"/>',
        '    <origin xyz="0 0 0" rpy="0 0 0"/>',
        '  </joint>',
    ]
    for joint in JOINTS:
        lines.append('')
        locked = three_axis and joint['name'] in ('joint_4', 'joint_5', 'joint_6')
        lines += joint_xml(joint, locked)
        lines += link_xml(links[joint['child']])
    lines += [
        '',
        '  <!-- tool0: flange face, z out of the flange (along axis 6), x down at q = 0. -->',
        '  <link name="tool0"/>',
        '  <joint name="joint_6-tool0" type="fixed">',
        '    <parent link="link_6"/>',
        '    <child link="tool0"/>',
        f'    <origin xyz="{vec((X_FLANGE, 0.0, 0.0))}" rpy="{vec((0.0, HALF_PI, 0.0))}"/>',
        '  </joint>',
        '</robot>',
        '',
    ]
    return '\n'.join(lines)


#: Output files and the :func:`render` argument for each.
OUTPUTS = {'almega16.urdf': False, 'almega16_3axis.urdf': True}


def main(argv=None) -> int:
    """Write (or with ``--check`` verify) both URDF files; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--check', action='store_true',
                        help='do not write; exit 1 if a file differs from the generator output')
    parser.add_argument('--outdir', type=Path, default=HERE, help='output directory')
    args = parser.parse_args(argv)
    stale = []
    for fname, three_axis in OUTPUTS.items():
        path = args.outdir / fname
        text = render(three_axis)
        if args.check:
            if not path.is_file() or path.read_text(encoding='utf-8') != text:
                stale.append(str(path))
        else:
            path.write_text(text, encoding='utf-8')
            print(f'wrote {path}')
    if stale:
        print('out of date (run urdf/generate_almega16.py): ' + ', '.join(stale),
              file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
