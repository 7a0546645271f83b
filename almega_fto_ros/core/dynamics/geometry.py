"""The arm's collision geometry as sampled surfaces: points with outward normals per body.

Each actuated joint j of a :class:`~.model.RobotModel` moves one rigid body (its child link
plus the links fixed to it or below locked joints, as the model merges them). The URDF's
``<collision>`` elements of those links are read with Pinocchio's URDF geometry parser (the
shapes are coal's, Pinocchio's collision library, which the ``pin`` wheel brings) and reduced
with the same locked joints as the model, so each shape is placed in the frame of the joint
that moves it. Supported shapes: box, cylinder, sphere and capsule (sampled analytically) and
meshes (coal reads them; each triangle is subdivided and its centroids sampled, with the face
normal from the triangle's winding, outward for a closed mesh of counter-clockwise faces).

A surface is sampled on a grid of about ``spacing`` [m] between neighbouring points, so every
point of the surface is within about ``spacing`` / sqrt(2) of a sample. The samples are in the
joint frame: the contact localization maps them to the base frame with the joint's placement.

Pure numpy + Pinocchio/coal: no rclpy.
"""

import math
from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np
import pinocchio as pin

from ...errors import ModelError, ParameterError
from .model import RobotModel

#: Shapes sampled analytically (coal class names) and meshes.
SHAPES = ('Box', 'Cylinder', 'Sphere', 'Capsule', 'mesh')


@dataclass
class BodySurface:
    """The sampled collision surface of the body that joint ``joint`` moves.

    Attributes:
        joint: 0-based index of the actuated joint (in ``model.joint_names``).
        links: The URDF links whose collision shapes make up the body.
        points: Surface points in the joint frame [m], (P, 3).
        normals: Outward unit normals there, (P, 3).
        link_index: Index into ``links`` of each point, (P,).
        spacing: The sampling spacing [m].
    """

    joint: int
    links: List[str]
    points: np.ndarray
    normals: np.ndarray
    link_index: np.ndarray
    spacing: float

    def subset(self, keep: np.ndarray) -> 'BodySurface':
        """Return the surface restricted to the points ``keep`` (a mask or indices)."""
        return BodySurface(self.joint, self.links, self.points[keep], self.normals[keep],
                           self.link_index[keep], self.spacing)


def _grid(length: float, spacing: float) -> np.ndarray:
    """Return cell centres covering [-length/2, length/2] at about ``spacing`` [m]."""
    count = max(1, int(math.ceil(length / spacing - 1e-9)))
    return (np.arange(count) + 0.5) * (length / count) - 0.5 * length


def sample_box(half: Sequence[float], spacing: float) -> Tuple[np.ndarray, np.ndarray]:
    """Return (points, outward normals) on the faces of a box of half sides ``half`` [m],
    centred at the origin, axes along the shape frame."""
    half = np.asarray(half, dtype=float)
    pts, nrm = [], []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        gu, gv = np.meshgrid(_grid(2 * half[u], spacing), _grid(2 * half[v], spacing),
                             indexing='ij')
        for sign in (1.0, -1.0):
            p = np.zeros((gu.size, 3))
            p[:, u], p[:, v], p[:, axis] = gu.ravel(), gv.ravel(), sign * half[axis]
            n = np.zeros_like(p)
            n[:, axis] = sign
            pts.append(p)
            nrm.append(n)
    return np.vstack(pts), np.vstack(nrm)


def _disc(radius: float, spacing: float) -> np.ndarray:
    """Return (x, y) points covering a disc of ``radius`` [m] in rings at about ``spacing``."""
    rings = max(1, int(math.ceil(radius / spacing - 1e-9)))
    out = []
    for k in range(rings):
        rho = (k + 0.5) * radius / rings
        count = max(1, int(math.ceil(2 * math.pi * rho / spacing)))
        phi = (np.arange(count) + 0.5 * (k % 2)) * (2 * math.pi / count)
        out.append(np.column_stack([rho * np.cos(phi), rho * np.sin(phi)]))
    return np.vstack(out)


def _tube(radius: float, half_length: float, spacing: float) -> Tuple[np.ndarray, np.ndarray]:
    """Return the lateral surface of a cylinder along z (points, outward normals)."""
    count = max(3, int(math.ceil(2 * math.pi * radius / spacing)))
    phi = (np.arange(count) + 0.5) * (2 * math.pi / count)
    z = _grid(2 * half_length, spacing) if half_length > 0 else np.zeros(0)
    gp, gz = np.meshgrid(phi, z, indexing='ij')
    n = np.column_stack([np.cos(gp.ravel()), np.sin(gp.ravel()), np.zeros(gp.size)])
    p = n * radius
    p[:, 2] = gz.ravel()
    return p, n


def sample_cylinder(radius: float, half_length: float,
                    spacing: float) -> Tuple[np.ndarray, np.ndarray]:
    """Return (points, outward normals) on a solid cylinder along z: side and both caps."""
    side_p, side_n = _tube(radius, half_length, spacing)
    disc = _disc(radius, spacing)
    pts, nrm = [side_p], [side_n]
    for sign in (1.0, -1.0):
        pts.append(np.column_stack([disc, np.full(len(disc), sign * half_length)]))
        nrm.append(np.tile([0.0, 0.0, sign], (len(disc), 1)))
    return np.vstack(pts), np.vstack(nrm)


def _fibonacci(count: int) -> np.ndarray:
    """Return ``count`` nearly uniform unit vectors (the Fibonacci sphere)."""
    k = np.arange(count) + 0.5
    z = 1.0 - 2.0 * k / count
    rho = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])


def sample_sphere(radius: float, spacing: float) -> Tuple[np.ndarray, np.ndarray]:
    """Return (points, outward normals) on a sphere of ``radius`` [m] at the origin."""
    n = _fibonacci(max(4, int(math.ceil(4 * math.pi * radius ** 2 / spacing ** 2))))
    return n * radius, n


def sample_capsule(radius: float, half_length: float,
                   spacing: float) -> Tuple[np.ndarray, np.ndarray]:
    """Return (points, outward normals) on a capsule along z: a tube and two half spheres."""
    side_p, side_n = _tube(radius, half_length, spacing)
    ball = _fibonacci(max(4, int(math.ceil(4 * math.pi * radius ** 2 / spacing ** 2))))
    pts, nrm = [side_p], [side_n]
    for sign in (1.0, -1.0):
        cap = ball[ball[:, 2] * sign >= 0]
        pts.append(cap * radius + [0.0, 0.0, sign * half_length])
        nrm.append(cap)
    return np.vstack(pts), np.vstack(nrm)


def sample_mesh(vertices: np.ndarray, triangles: np.ndarray,
                spacing: float) -> Tuple[np.ndarray, np.ndarray]:
    """Return (points, normals) on a triangle mesh, about ``spacing`` [m] apart.

    Each triangle (apex A opposite its longest side BC) is covered by the grid
    p = A + u ((B - A) + v (C - B)), u in (0, 1) in ceil(height / spacing) steps and v in
    (0, 1) in ceil(|BC| / spacing) steps (cell centres), so a long thin triangle gets a row
    of points, not a square grid; the points are then thinned to one per ``spacing`` cube.

    Args:
        vertices: (V, 3) [m].
        triangles: (T, 3) vertex indices, counter-clockwise seen from outside.
        spacing: [m].
    """
    tri = vertices[np.asarray(triangles, dtype=int)]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    good = area2 > 1e-14
    tri, cross, area2 = tri[good], cross[good], area2[good]
    normal = cross / area2[:, None]
    sides = np.stack([np.linalg.norm(tri[:, 2] - tri[:, 1], axis=1),   # opposite vertex 0
                      np.linalg.norm(tri[:, 0] - tri[:, 2], axis=1),
                      np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1)], axis=1)
    apex = np.argmax(sides, axis=1)
    length = sides[np.arange(len(tri)), apex]
    height = area2 / np.maximum(length, 1e-300)
    nu = np.maximum(1, np.ceil(height / spacing)).astype(int)
    nv = np.maximum(1, np.ceil(length / spacing)).astype(int)
    pts, nrm = [], []
    for k in range(len(tri)):
        a = tri[k, apex[k]]
        b, c = tri[k, (apex[k] + 1) % 3], tri[k, (apex[k] + 2) % 3]
        u = (np.arange(nu[k]) + 0.5) / nu[k]
        v = (np.arange(nv[k]) + 0.5) / nv[k]
        gu, gv = np.meshgrid(u, v, indexing='ij')
        p = a + gu.reshape(-1, 1) * ((b - a) + gv.reshape(-1, 1) * (c - b))
        pts.append(p)
        nrm.append(np.broadcast_to(normal[k], p.shape))
    points, normals = np.vstack(pts), np.vstack(nrm)
    keep = thin(points, spacing)
    return points[keep], normals[keep]


def thin(points: np.ndarray, spacing: float) -> np.ndarray:
    """Return the indices of one point per cube of side ``spacing`` [m] (the first found)."""
    if not len(points):
        return np.zeros(0, dtype=int)
    cells = np.floor(points / spacing).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    key = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
    _, first = np.unique(key, return_index=True)
    return np.sort(first)


class CellIndex:
    """The points of a surface sorted into cubic cells of side ``cell`` [m], for the points
    within ``cell`` of a query point (numpy only: a node imports no scipy).

    Args:
        points: (P, 3) [m].
        cell: The cell side [m], > 0: queries up to this radius.
    """

    def __init__(self, points: np.ndarray, cell: float) -> None:
        self.points = np.asarray(points, dtype=float)
        self.cell = float(cell)
        cells = np.floor(self.points / self.cell).astype(np.int64)
        self.low = cells.min(axis=0) - 1
        self.span = cells.max(axis=0) - self.low + 2
        key = self._key(cells)
        self.order = np.argsort(key, kind='stable')
        self.sorted_keys = key[self.order]

    def _key(self, cells: np.ndarray) -> np.ndarray:
        c = cells - self.low
        return (c[..., 0] * self.span[1] + c[..., 1]) * self.span[2] + c[..., 2]

    def within(self, p: np.ndarray, radius: float) -> np.ndarray:
        """Return the indices of the points within ``radius`` (<= ``cell``) of ``p`` [m]."""
        centre = np.floor(np.asarray(p, dtype=float) / self.cell).astype(np.int64)
        offsets = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1)
                            for k in (-1, 0, 1)])
        cells = np.clip(centre + offsets, self.low, self.low + self.span - 1)
        keys = np.unique(self._key(cells))
        lo = np.searchsorted(self.sorted_keys, keys, side='left')
        hi = np.searchsorted(self.sorted_keys, keys, side='right')
        idx = np.concatenate([self.order[a:b] for a, b in zip(lo, hi)]) if len(keys) else \
            np.zeros(0, dtype=int)
        d = self.points[idx] - p
        return np.sort(idx[np.einsum('pi,pi->p', d, d) <= radius * radius])


def sample_shape(shape, spacing: float) -> Tuple[np.ndarray, np.ndarray]:
    """Return (points, outward normals) on a coal collision shape, in its own frame.

    Raises:
        ModelError: On a shape type that is not supported (:data:`SHAPES`).
    """
    kind = type(shape).__name__
    if kind == 'Box':
        return sample_box(np.asarray(shape.halfSide, dtype=float), spacing)
    if kind == 'Cylinder':
        return sample_cylinder(float(shape.radius), float(shape.halfLength), spacing)
    if kind == 'Sphere':
        return sample_sphere(float(shape.radius), spacing)
    if kind == 'Capsule':
        return sample_capsule(float(shape.radius), float(shape.halfLength), spacing)
    if hasattr(shape, 'num_vertices') and hasattr(shape, 'tri_indices'):
        vertices = np.array(shape.vertices(), dtype=float).reshape(-1, 3)
        tris = np.array([[shape.tri_indices(i)[k] for k in range(3)]
                         for i in range(shape.num_tris)], dtype=int)
        return sample_mesh(vertices, tris, spacing)
    raise ModelError(f"collision shape {kind} is not supported (supported: {list(SHAPES)})")


def collision_geometry(model: RobotModel, package_dirs: Optional[Sequence[str]] = None):
    """Return Pinocchio's collision GeometryModel of ``model``'s URDF, reduced like the model
    (shapes placed in the frames of the actuated joints).

    Args:
        model: The robot model (its ``urdf_xml``).
        package_dirs: Directories holding the packages of ``package://`` mesh URIs
            (default: :func:`almega_fto_ros.resources.package_dirs`).

    Raises:
        ModelError: If the URDF's collision elements cannot be read (a mesh not found).
    """
    from ...resources import package_dirs as default_dirs
    if not model.urdf_xml:
        raise ModelError('the robot model carries no URDF text: no collision geometry')
    dirs = [str(d) for d in (default_dirs() if package_dirs is None else package_dirs)]
    full = pin.buildModelFromXML(model.urdf_xml)
    try:
        geom = pin.buildGeomFromUrdfString(full, model.urdf_xml, pin.GeometryType.COLLISION,
                                           package_dirs=dirs)
    except (RuntimeError, ValueError) as exc:
        raise ModelError(f'cannot read the collision geometry of the URDF: {exc}') from None
    movable = [full.names[i] for i in range(1, full.njoints)]
    lock = [full.getJointId(j) for j in movable if j not in model.joint_names]
    if lock:
        _, geom = pin.buildReducedModel(full, geom, lock, pin.neutral(full))
    return geom


def body_surfaces(model: RobotModel, spacing: float = 0.01,
                  package_dirs: Optional[Sequence[str]] = None) -> List[Optional[BodySurface]]:
    """Sample the collision surface of every body of ``model``.

    Args:
        model: The robot model.
        spacing: Distance between neighbouring samples [m], > 0.
        package_dirs: See :func:`collision_geometry`.

    Returns:
        One :class:`BodySurface` per actuated joint (None for a body without collision
        geometry); shapes on the fixed base are left out (no joint moves them).

    Raises:
        ParameterError: On a spacing that is not > 0.
        ModelError: See :func:`collision_geometry` and :func:`sample_shape`.
    """
    if not (np.isfinite(spacing) and spacing > 0):
        raise ParameterError('localization.spacing', spacing, 'a distance > 0 [m]')
    geom = collision_geometry(model, package_dirs)
    pm = model.pin_model
    parts: List[list] = [[] for _ in range(model.n)]
    for go in geom.geometryObjects:
        if go.parentJoint == 0:
            continue
        joint = model.joint_names.index(pm.names[go.parentJoint])
        link = pm.frames[go.parentFrame].name if go.parentFrame < len(pm.frames) else go.name
        p, n = sample_shape(go.geometry, spacing)
        placement = go.placement
        parts[joint].append((link, p @ placement.rotation.T + placement.translation,
                             n @ placement.rotation.T))
    out: List[Optional[BodySurface]] = []
    for j, items in enumerate(parts):
        if not items:
            out.append(None)
            continue
        links = sorted({link for link, _, _ in items}, key=[i[0] for i in items].index)
        out.append(BodySurface(
            j, links, np.vstack([p for _, p, _ in items]), np.vstack([n for _, _, n in items]),
            np.concatenate([np.full(len(p), links.index(link)) for link, p, _ in items]),
            float(spacing)))
    return out
