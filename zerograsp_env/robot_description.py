"""The Franka Panda description shared by Pinocchio (IK) and MuJoCo (simulation).

Both load the Panda URDF of the ``example-robot-data`` package, so inverse kinematics and the
simulator use one kinematic model. MuJoCo reads neither COLLADA (``.dae``) nor ``package://``
paths, so :func:`mujoco_ready_urdf` converts the visual meshes to OBJ with trimesh and writes a
copy of the URDF with absolute mesh paths into the user cache, keyed by the content hash of the
original URDF.
"""

from __future__ import annotations

import importlib.metadata
import re
from pathlib import Path

import numpy as np

from .cache import atomic_write_bytes, cache_dir, content_hash
from .errors import AssetError

__all__ = [
    "ARM_JOINT_NAMES",
    "FINGER_JOINT_NAMES",
    "TCP_FRAME",
    "HAND_FRAME",
    "HOME_QPOS_RAD",
    "panda_urdf_path",
    "mujoco_ready_urdf",
]

ARM_JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINT_NAMES = ("panda_finger_joint1", "panda_finger_joint2")
HAND_FRAME = "panda_hand"
#: Tool centre point: centre between the finger pads, 0.1034 m along the hand's z axis.
TCP_FRAME = "panda_hand_tcp"
#: Home configuration [rad]: the hand is above and behind the pick area, out of the camera's view.
HOME_QPOS_RAD = np.array([-1.2, -0.6, 0.0, -2.4, 0.0, 1.85, 0.785 - 1.2])

_URDF_RELATIVE = "robots/panda_description/urdf/panda.urdf"


def panda_urdf_path() -> Path:
    """Path of the Panda URDF installed by the ``example-robot-data`` PyPI package.

    Raises:
        AssetError: The package is not installed or does not contain the Panda.
    """
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:
        raise AssetError(
            "the 'example-robot-data' package is not installed; run `pip install example-robot-data`"
        ) from exc
    for f in dist.files or []:
        if str(f).endswith(_URDF_RELATIVE):
            path = Path(dist.locate_file(f)).resolve()
            if path.is_file():
                return path
    raise AssetError(f"example-robot-data is installed but has no file ending in {_URDF_RELATIVE}")


def _package_root(urdf: Path) -> Path:
    # .../share/example-robot-data/robots/panda_description/urdf/panda.urdf -> .../share/example-robot-data
    return urdf.parents[3]


def mujoco_ready_urdf() -> Path:
    """Return a cached copy of the Panda URDF that MuJoCo can compile.

    Visual DAE meshes become OBJ files, ``package://`` URIs become absolute paths, and a
    ``<mujoco>`` compiler block keeps fixed links (``fusestatic="false"``) so that the TCP and
    hand frames survive as bodies.
    """
    import trimesh

    src = panda_urdf_path()
    text = src.read_text()
    out_dir = cache_dir("panda") / content_hash(text.encode(), "mujoco-urdf-v1")
    out = out_dir / "panda_mujoco.urdf"
    if out.is_file():
        return out
    root = _package_root(src)

    def convert(match: re.Match[str]) -> str:
        rel = match.group(1)
        mesh_path = root / rel
        if not mesh_path.is_file():
            raise AssetError(f"Panda mesh referenced by {src} is missing: {mesh_path}")
        if mesh_path.suffix.lower() == ".dae":
            obj_path = out_dir / "visual" / (mesh_path.stem + ".obj")
            if not obj_path.is_file():
                scene = trimesh.load(mesh_path, force="scene")
                mesh = scene.to_mesh() if hasattr(scene, "to_mesh") else scene.dump(concatenate=True)
                atomic_write_bytes(obj_path, mesh.export(file_type="obj").encode())
            return f'filename="{obj_path}"'
        return f'filename="{mesh_path}"'

    new_text = re.sub(r'filename="package://example-robot-data/([^"]+)"', convert, text)
    new_text = new_text.replace(
        '<robot name="panda" xmlns:xacro="http://www.ros.org/wiki/xacro">',
        '<robot name="panda" xmlns:xacro="http://www.ros.org/wiki/xacro">\n'
        '  <mujoco><compiler discardvisual="false" fusestatic="false" strippath="false"/></mujoco>',
        1,
    )
    if "<mujoco>" not in new_text:
        raise AssetError(f"unexpected <robot> tag in {src}; cannot add the MuJoCo compiler block")
    atomic_write_bytes(out, new_text.encode())
    return out
