"""Write the small metric test meshes in this folder (OBJ + MTL with a diffuse colour ``Kd``).

Run once from the repository root: ``.venv/bin/python assets/metric_objects/make_meshes.py``.
The output is deterministic. Units are metres (load with ``scale="keep"``); each object fits the
Panda's 0.08 m opening along some axis:

* ``mug``: revolved cup (outer radius 36 mm, height 90 mm, 6 mm wall) with a tube handle whose
  ends are buried in the wall. The handle is a second closed shell overlapping the wall by a
  few mm, as in many scanned / hand-made meshes (mass counts the overlap twice: < 1 %).
* ``can``: soda can, radius 33 mm, height 122 mm, with a 2.5 mm recessed lid (nearly convex:
  one hull, since the lid's recess is under the decomposition's 3 mm concavity bound).
* ``box``: 50 x 70 x 160 mm box.
* ``blob``: a bent, bumpy, elongated ellipsoid about 130 x 44 x 40 mm (non-convex).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent


def _revolve(profile_rz: list[tuple[float, float]], sections: int) -> trimesh.Trimesh:
    mesh = trimesh.creation.revolve(np.asarray(profile_rz, dtype=float), sections=sections)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _tube(path_xyz: np.ndarray, radius: float, sides: int = 12) -> trimesh.Trimesh:
    """Closed tube of circular cross-section along an open polyline, with flat end caps."""
    n = len(path_xyz)
    tangents = np.gradient(path_xyz, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    ref = np.array([0.0, 1.0, 0.0])  # the path lies in the xz plane, so y is never tangent
    u = np.cross(tangents, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(tangents, u)
    ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = (np.cos(ang)[None, :, None] * u[:, None] + np.sin(ang)[None, :, None] * v[:, None])
    verts = (path_xyz[:, None] + radius * ring).reshape(-1, 3)
    faces = []
    for i in range(n - 1):
        for j in range(sides):
            a, b = i * sides + j, i * sides + (j + 1) % sides
            c, d = a + sides, b + sides
            faces += [(a, b, d), (a, d, c)]
    start, end = len(verts), len(verts) + 1
    verts = np.vstack([verts, path_xyz[0], path_xyz[-1]])
    last = (n - 1) * sides
    for j in range(sides):
        faces.append((start, (j + 1) % sides, j))
        faces.append((end, last + j, last + (j + 1) % sides))
    mesh = trimesh.Trimesh(verts, np.asarray(faces), process=False)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def mug() -> trimesh.Trimesh:
    r, h, wall, bottom = 0.036, 0.090, 0.006, 0.010
    body = _revolve([(0, 0), (r, 0), (r, h), (r - wall, h), (r - wall, bottom), (0, bottom)], 32)
    # Handle: arc of radius 25 mm in the xz plane; its ends sit mid-wall (x = r - wall / 2).
    arc_r, end_angle = 0.025, np.radians(105.0)
    cx = (r - wall / 2) - arc_r * np.cos(end_angle)
    t = np.linspace(-end_angle, end_angle, 13)
    path = np.stack([cx + arc_r * np.cos(t), np.zeros_like(t), h / 2 + arc_r * np.sin(t)], axis=1)
    return trimesh.util.concatenate([body, _tube(path, 0.005)])


def can() -> trimesh.Trimesh:
    r, h = 0.033, 0.122
    profile = [(0, 0), (r - 0.003, 0), (r, 0.004), (r, h - 0.006), (r - 0.003, h),
               (r - 0.006, h), (r - 0.006, h - 0.0025), (0, h - 0.0025)]
    return _revolve(profile, 32)


def box() -> trimesh.Trimesh:
    mesh = trimesh.creation.box((0.05, 0.07, 0.16))
    mesh.apply_translation((0, 0, 0.08))
    return mesh


def blob() -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(3, radius=1.0)
    p = mesh.vertices
    bumps = 1.0 + 0.06 * np.sin(5 * p[:, 0]) * np.cos(4 * p[:, 1] + 1.0)
    p = p * bumps[:, None] * np.array([0.065, 0.022, 0.020])
    p[:, 2] += 0.35 * p[:, 0] ** 2 / 0.065  # bend like a banana
    mesh.vertices = p
    return mesh


OBJECTS = {  # name -> (builder, Kd diffuse colour)
    "mug": (mug, (0.80, 0.15, 0.10)),
    "can": (can, (0.10, 0.35, 0.80)),
    "box": (box, (0.90, 0.75, 0.20)),
    "blob": (blob, (0.30, 0.70, 0.25)),
}


def write_obj(name: str, mesh: trimesh.Trimesh, kd: tuple[float, float, float]) -> None:
    lines = [f"# {name}: metric test mesh written by make_meshes.py (units: m)",
             f"mtllib {name}.mtl", f"o {name}"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertices]
    lines.append(f"usemtl {name}")
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    (HERE / f"{name}.obj").write_text("\n".join(lines) + "\n")
    (HERE / f"{name}.mtl").write_text(
        f"newmtl {name}\nKa 0.000000 0.000000 0.000000\n"
        f"Kd {kd[0]:.6f} {kd[1]:.6f} {kd[2]:.6f}\nKs 0.100000 0.100000 0.100000\nNs 20.0\nd 1.0\n"
    )


def main() -> None:
    for name, (build, kd) in OBJECTS.items():
        mesh = build()
        assert mesh.is_watertight and mesh.volume > 0, name
        write_obj(name, mesh, kd)
        print(f"{name}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces, "
              f"extents {np.round(mesh.extents * 1000).astype(int)} mm")


if __name__ == "__main__":
    main()
