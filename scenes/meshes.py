"""Triangle meshes of the camera's surfaces with exact vertex positions and normals.

Order of calls: `optics_meshes(optics)` -> {name: Mesh} in the optics frame;
`write_ply(mesh, path)` writes one for Mitsuba (binary PLY, float32 positions and normals).
A Mesh is three numpy arrays: no mesh library is needed to hold or write one.
Mitsuba interpolates the vertex normals, so refraction and reflection follow the analytic
surface; positions lie on the true surface at the vertices (flat facets in between: ~3 nm
from a lens cap of 120 x 512, ~0.03 nm from a 1-wave mirror on a 201 x 201 grid). A
figured filter face is a polar grid of 120 x 512 like a lens cap; a flat one a coarse disk.

Orientation: a dielectric's normals point out of the glass (Mitsuba puts the interior on
the side opposite the normal); a mirror's normals face the incoming light.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .optics import FiguredPlane, Mirror, Optics

RINGS, SECTORS = 120, 512


def _polar_grid(radius: float, rings: int = RINGS, sectors: int = SECTORS, inner: float = 0.0):
    """x, y (V,) of a polar grid and its faces (F, 3); a centre vertex when inner is 0."""
    rs = np.linspace(inner, radius, rings + 1)
    if inner == 0:
        rs = rs[1:]
    ph = np.linspace(0, 2 * np.pi, sectors, endpoint=False)
    x = (rs[:, None] * np.cos(ph)).ravel()
    y = (rs[:, None] * np.sin(ph)).ravel()
    faces = []
    idx = np.arange(len(rs) * sectors).reshape(len(rs), sectors)
    nxt = np.roll(idx, -1, axis=1)
    a, b, c, d = idx[:-1], nxt[:-1], idx[1:], nxt[1:]
    faces.append(np.stack([a, c, b], -1).reshape(-1, 3))
    faces.append(np.stack([b, c, d], -1).reshape(-1, 3))
    if inner == 0:
        ctr = len(x)
        x, y = np.append(x, 0.0), np.append(y, 0.0)
        faces.append(np.stack([np.full(sectors, ctr), idx[0], nxt[0]], -1))
    return x, y, np.concatenate(faces)


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh: vertices (n, 3) mm, faces (m, 3) vertex indices, vertex_normals
    (n, 3) unit; nothing is merged or reordered."""

    vertices: np.ndarray
    faces: np.ndarray
    vertex_normals: np.ndarray

    def translated(self, offset) -> "Mesh":
        """The same mesh moved by offset (3,) mm."""
        return Mesh(self.vertices + np.asarray(offset, float), self.faces, self.vertex_normals)


def oriented_mesh(v, f, n) -> Mesh:
    """A mesh whose face winding agrees with the given vertex normals."""
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    flip = np.einsum("ij,ij->i", fn, n[f].mean(axis=1)) < 0
    f = np.where(flip[:, None], f[:, ::-1], f)
    return Mesh(np.asarray(v, float), np.asarray(f, np.int64), np.asarray(n, float))


def spherical_cap(vertex_z: float, radius: float, clear_radius: float, *, convex_to_plus_z:
                  bool, outward_plus_z: bool) -> Mesh:
    """The cap of a sphere through (0, 0, vertex_z) with its centre on the z axis, out to
    clear_radius. Normals point to +z when outward_plus_z."""
    x, y, f = _polar_grid(clear_radius)
    r2 = x * x + y * y
    sag = radius - np.sqrt(radius * radius - r2)
    z = vertex_z - sag if convex_to_plus_z else vertex_z + sag
    cz = vertex_z - radius if convex_to_plus_z else vertex_z + radius
    v = np.stack([x, y, z], 1)
    n = (v - [0.0, 0.0, cz]) / radius
    n *= np.sign(n[:, 2:3]) * (1 if outward_plus_z else -1)
    return oriented_mesh(v, f, n)


def plane_disk(centre: np.ndarray, normal: np.ndarray, radius: float, inner: float = 0.0
               ) -> Mesh:
    """A flat disk (or annulus) through centre with the given unit normal."""
    x, y, f = _polar_grid(radius, rings=8, sectors=2048 if inner else 128, inner=inner)
    normal = np.asarray(normal, float)
    u = np.cross(normal, [0.0, 1.0, 0.0] if abs(normal[1]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(normal, u)
    if inner:  # an annulus is placed around its own centre (the stop offset)
        u, w = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    v = centre + x[:, None] * u + y[:, None] * w
    return oriented_mesh(v, f, np.broadcast_to(normal, v.shape).copy())


def figured_disk(plane: FiguredPlane, radius: float, *, outward_sign: float = 1.0
                 ) -> Mesh:
    """A figured plane (scenes.optics.FiguredPlane) out to radius on a fine polar grid,
    vertices on the surface and normals analytic; normals along outward_sign * n."""
    x, y, f = _polar_grid(radius)
    p, n = plane.surface(x, y)
    return oriented_mesh(p, f, outward_sign * n)


def mirror_mesh(m: Mirror) -> Mesh:
    """The figured mirror on an m.grid x m.grid vertex grid with analytic normals, in the
    built mirror's own axes (tilt and decentre included)."""
    s = np.linspace(-m.half_mm, m.half_mm, m.grid)
    a, b = np.meshgrid(s, s, indexing="ij")
    p, n = m.surface(a.ravel(), b.ravel())
    idx = np.arange(m.grid * m.grid).reshape(m.grid, m.grid)
    q0, q1, q2, q3 = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
    f = np.concatenate([np.stack([q0, q1, q2], -1).reshape(-1, 3),
                        np.stack([q1, q3, q2], -1).reshape(-1, 3)])
    return oriented_mesh(p, f, n)


def optics_meshes(optics: Optics) -> dict[str, Mesh]:
    """Every glass, stop and mirror surface of optics, by name (see module docstring).
    The thin lens and the CCD are not meshes (Mitsuba disk and rectangle shapes)."""
    out = {}
    f = optics.filter
    if f is not None:  # normals out of the glass: +n at the front face, -n at the back
        for name, face, sign in (("filter_front", f["front"], 1.0),
                                 ("filter_back", f["back"], -1.0)):
            out[name] = (plane_disk(face.centre, sign * face.n, f["radius_mm"])
                         if face.figure.is_flat else
                         figured_disk(face, f["radius_mm"], outward_sign=sign))
    lens = optics.lens
    if lens["kind"] == "thick":
        h = lens["centre_thickness_mm"] / 2
        out["lens_front"] = spherical_cap(h, lens["radius_front_mm"], lens["clear_radius_mm"],
                                          convex_to_plus_z=True, outward_plus_z=True)
        out["lens_back"] = spherical_cap(-h, lens["radius_back_mm"], lens["clear_radius_mm"],
                                         convex_to_plus_z=False, outward_plus_z=False)
    c = np.array([*optics.stop_centre_mm, optics.stop_z_mm])
    out["stop"] = plane_disk(c, np.array([0.0, 0.0, 1.0]), 9.0, inner=optics.stop_radius_mm)
    # a second sheet 10 um behind, 10 um wider: it stops the rare ray that slips through a
    # shared edge of the first (Embree is not watertight) and never clips a ray that passes
    out["stop_back"] = plane_disk(c - [0.0, 0.0, 0.01], np.array([0.0, 0.0, 1.0]), 9.0,
                                  inner=optics.stop_radius_mm + 0.01)
    for k, m in enumerate(optics.mirrors, start=1):
        out[f"mirror{k}"] = mirror_mesh(m)
    return out


def ply_bytes(mesh: Mesh) -> bytes:
    """Binary little-endian PLY: float32 x y z nx ny nz per vertex, a uchar count and
    int32 indices per face (the layout Mitsuba's `ply` shape reads)."""
    n, m = len(mesh.vertices), len(mesh.faces)
    header = ("ply\nformat binary_little_endian 1.0\ncomment bcam-lab scenes.meshes\n"
              f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
              "property float nx\nproperty float ny\nproperty float nz\n"
              f"element face {m}\nproperty list uchar int vertex_indices\nend_header\n")
    vert = np.concatenate([mesh.vertices, mesh.vertex_normals], axis=1).astype("<f4")
    face = np.zeros(m, dtype=[("count", "u1"), ("index", "<i4", (3,))])
    face["count"], face["index"] = 3, mesh.faces
    return header.encode("ascii") + vert.tobytes() + face.tobytes()


def write_ply(mesh: Mesh, path: str) -> None:
    """The mesh as `ply_bytes`, at path."""
    with open(path, "wb") as fh:
        fh.write(ply_bytes(mesh))
