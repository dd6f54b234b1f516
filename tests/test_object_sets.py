"""The dataset's object set: the procedural library plus benchmark-style URDF folders (policy/data/object_sets.py)."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from policy.data.library import LibraryConfig
from policy.data.object_sets import ObjectSet, ObjectSetConfig
from zerograsp_env.errors import ZeroGraspError

_LIBRARY = LibraryConfig(num_objects=11, families=("box",))


def _urdf_folder(directory: Path, names: list[str], extents=(0.05, 0.04, 0.03)) -> Path:
    """Single-link URDFs of boxes (visual and collision mesh), as the benchmark's folders."""
    directory.mkdir(parents=True, exist_ok=True)
    box = trimesh.creation.box(extents=extents)
    for name in names:
        box.export(directory / f"{name}_visual.obj")
        box.export(directory / f"{name}_collision.obj")
        (directory / f"{name}.urdf").write_text(
            f'<?xml version="1.0"?>\n<robot name="{name}"><link name="base_link">'
            '<inertial><mass value="0.2"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>'
            f'<visual><geometry><mesh filename="{name}_visual.obj"/></geometry></visual>'
            f'<collision><geometry><mesh filename="{name}_collision.obj"/></geometry></collision>'
            "</link></robot>\n")
    return directory


def test_benchmark_folders_join_the_library_with_a_held_out_val_part(tmp_path):
    pile = _urdf_folder(tmp_path / "pile", [f"p{i}" for i in range(10)])
    packed = _urdf_folder(tmp_path / "packed", [f"q{i}" for i in range(5)])
    cfg = ObjectSetConfig(library=_LIBRARY, pile_dir=str(pile), packed_dir=str(packed), val_fraction=0.2)
    objects = ObjectSet(cfg)
    train, val = objects.ids("train"), objects.ids("val")
    bench_train = [i for i in train if "-" in i]
    bench_val = [i for i in val if "-" in i]
    assert len(bench_val) == 2 + 1 and len(bench_train) == 8 + 4  # 20 % of each folder held out
    assert not set(bench_train) & set(bench_val) and not any("-" in i for i in objects.ids("test"))
    assert objects.ids("train", "pile") == sorted(i for i in bench_train if i.startswith("pile-"))
    assert objects.ids("train", "library") == [i for i in train if "-" not in i]
    assert ObjectSet(cfg).ids("val") == val  # deterministic
    oid = bench_train[0]
    assert objects.family(oid) == oid.split("-")[0]
    asset = objects.asset(oid)
    assert asset.name == oid
    scale = cfg.pile_scale if oid.startswith("pile-") else cfg.packed_scale
    np.testing.assert_allclose(np.sort(asset.extents_m), np.sort([0.05, 0.04, 0.03]) * scale, atol=1e-6)


def test_bad_folders_are_named_in_the_error(tmp_path):
    with pytest.raises(ZeroGraspError, match="pile_dir .* is not a folder"):
        ObjectSet(ObjectSetConfig(library=_LIBRARY, pile_dir=str(tmp_path / "missing")))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ZeroGraspError, match="holds no .urdf file"):
        ObjectSet(ObjectSetConfig(library=_LIBRARY, packed_dir=str(tmp_path / "empty")))
    with pytest.raises(ZeroGraspError, match="val_fraction"):
        ObjectSetConfig(val_fraction=1.0)
