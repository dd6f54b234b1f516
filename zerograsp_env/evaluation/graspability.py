"""A priori graspability of the objects of a scene (stage: the privileged reference of the
comparison; for evaluation only), ``zerograsp-graspability``.

Some library objects cannot be picked by a parallel-jaw Panda hand in the pose they settle
in: wider than the 8 cm opening in every direction that clears the table (large flat blobs,
plates lying flat, a superquadric 8.4 cm across its narrowest axis). A success rate over all
objects mixes such objects with the policy's errors. This module marks, before any attempt,
which objects have at least one grasp that is known to work, so a report can also give the
rate over the objects a perfect policy could clear.

An object is *graspable* at the start of its scene when one of its successful executed tries
(``grasp_physics_ok == 1`` in the dataset's object record, see
:mod:`policy.data.object_store`: picked, lifted and shaken by the free-floating Panda hand with
the object resting on the table), moved to the object's true pose,

1. keeps the hand (opened by 1 cm) clear of the table and of the true surfaces of all objects
   while at least 10 of the object's own surface points stay between the pads, possibly after
   backing off up to 15 mm along the approach
   (:func:`zerograsp_env.hand.deepest_free_backoff`), and
2. has a pre-grasp, straight approach and lift that can be planned from the start
   configuration (:class:`zerograsp_env.reachability.ReachabilityChecker`, either finger order),
   checked best quality first for at most ``max_ik_checks`` grasps.

It reads true meshes and poses (``ZeroGraspPickEnv.privileged_objects()``), so no policy may
use it. It is evaluated once per scene, at reset: objects that are moved by later attempts keep
their flag.

CLI::

    zerograsp-graspability --objects test --scenes 20 --seed 0 \\
        --labels ~/.cache/zerograsp/datasets/zg --json runs/graspability.json

The objects are resolved as by ``zerograsp-compare`` (:mod:`.objects`), so the same options
give the same scenes.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from zerograsp_env.cli import command, config_from_args, config_parser
from zerograsp_env.errors import ZeroGraspError
from zerograsp_env.grasp import Grasp
from zerograsp_env.hand import deepest_free_backoff

from .evaluate import EvalConfig, check_run_fields, derive_config, make_env
from .objects import OBJECT_SCALES, resolve_objects
from .output import write_json

__all__ = [
    "GraspabilityConfig",
    "GraspabilityRunConfig",
    "ObjectGraspability",
    "graspability_for_scenes",
    "load_label_records",
    "main",
    "scene_graspability",
]


@dataclass(frozen=True)
class GraspabilityConfig:
    """Parameters of the graspability test.

    Attributes:
        obstacle_points: Surface points sampled per other object for the collision test.
        width_margin_m: Hand opening beyond the label's contact span [m] (the executor's).
        max_ik_checks: Collision-free label grasps checked for reachability, best first.
        backoffs_m: TCP offsets back along the approach tried for a colliding label grasp
            (labels are made without a table: a thin object's label may dip into it) [m].
        min_points_between_fingers: Surface points of the object (of ``obstacle_points``)
            that must stay between the pads at that offset.
        seed: Seed of the surface sampling.
    """

    obstacle_points: int = 3000
    backoffs_m: tuple[float, ...] = (0.0, 0.005, 0.01, 0.015)
    min_points_between_fingers: int = 10
    width_margin_m: float = 0.01
    max_ik_checks: int = 10
    seed: int = 0


@dataclass(frozen=True)
class ObjectGraspability:
    """Graspability of one object at the start of its scene.

    Attributes:
        name: Object name.
        label: Segmentation label (1..N).
        label_grasps: Physics-verified label grasps of the object (any pose).
        free_grasps: Of those, collision-free in this scene (table and objects) and not empty.
        reachable: One of the free grasps can be planned by the executor.
    """

    name: str
    label: int
    label_grasps: int
    free_grasps: int
    reachable: bool

    @property
    def graspable(self) -> bool:
        """At least one verified, collision-free and reachable grasp."""
        return self.reachable


def load_label_records(labels_dir: str | Path, names: Sequence[str]) -> dict[str, dict]:
    """The dataset's object records (``<labels_dir>/objects/<name>.npz``) of ``names``.

    Raises:
        ZeroGraspError: A record is missing (names the file and the command that makes it).
    """
    from policy.data.object_store import load_object_record, object_record_path

    records = {}
    for name in dict.fromkeys(names):
        path = object_record_path(labels_dir, name)
        if not Path(path).is_file():
            raise ZeroGraspError(
                f"no label record for object {name!r}: {path} is missing (the dataset generator "
                f"writes it: zerograsp-generate --out {labels_dir} ...)"
            )
        records[name] = load_object_record(labels_dir, name)
    return records


def scene_graspability(
    objects: Sequence,
    records: Mapping[str, dict],
    reachable: Callable[[Grasp], bool],
    config: GraspabilityConfig = GraspabilityConfig(),
    table_height_m: float = 0.0,
) -> list[ObjectGraspability]:
    """Graspability of every object of one scene; see the module docstring.

    Args:
        objects: ``ZeroGraspPickEnv.privileged_objects()`` (``label``, ``name``, ``asset``
            with ``vertices_m`` / ``faces`` in the object frame, ``T_world_object`` (4, 4)).
        records: Object records by name (:func:`load_label_records`).
        reachable: Whether the executor can plan a grasp (world frame).
        config: Test parameters.
        table_height_m: Height of the table plane in the world frame [m].
    """
    import trimesh

    from policy.data.scenes import grasp_set_from_record

    rng = np.random.default_rng(config.seed)
    surfaces = []
    for o in objects:
        mesh = trimesh.Trimesh(o.asset.vertices_m, o.asset.faces, process=False)
        mesh.apply_transform(o.T_world_object)
        surfaces.append(trimesh.sample.sample_surface(mesh, config.obstacle_points, seed=int(rng.integers(1 << 31)))[0])
    obstacles = np.concatenate(surfaces) if surfaces else np.zeros((0, 3))
    out = []
    for o in objects:
        if o.name not in records:
            raise ZeroGraspError(f"no label record for object {o.name!r}")
        gs = grasp_set_from_record(records[o.name])
        verified = np.flatnonzero(gs.physics_ok == 1)
        n_free, ok = 0, False
        if len(verified):
            world = gs.subset(verified).transformed(o.T_world_object)
            openings = world.openings_m(config.width_margin_m)
            tcp = world.tcp_positions()
            res = deepest_free_backoff(tcp, world.rotations, openings, obstacles,
                                       config.backoffs_m, table_height_m=table_height_m,
                                       min_points_between_fingers=config.min_points_between_fingers)
            free = np.flatnonzero(res.free)
            n_free = len(free)
            order = free[np.argsort(-world.quality[free], kind="stable")][: config.max_ik_checks]
            tcp = tcp - res.backoff_m[:, None] * world.rotations[:, :, 0]
            ok = any(reachable(Grasp(tcp[i], world.rotations[i], float(openings[i]))) for i in order)
        out.append(ObjectGraspability(o.name, int(o.label), len(verified), n_free, bool(ok)))
    return out


def graspability_for_scenes(eval_cfg, labels_dir: str | Path, config: GraspabilityConfig = GraspabilityConfig(),
                            progress: bool = True) -> dict:
    """Reset the evaluation's scenes (same seeds as
    :func:`zerograsp_env.evaluation.evaluate.evaluate`) and test every object.

    Args:
        eval_cfg: The :class:`~zerograsp_env.evaluation.evaluate.EvalConfig` whose scenes to test.
        labels_dir: Dataset folder with ``objects/<name>.npz`` records.
        config: Test parameters.
        progress: Progress bar.

    Returns:
        ``{"labels_dir", "config", "scenes": [{"scene", "objects": [ObjectGraspability as
        dict + "graspable"]}], "graspable", "objects"}``.
    """
    from tqdm import tqdm

    from zerograsp_env.reachability import ReachabilityChecker

    env = make_env(eval_cfg)
    planner = ReachabilityChecker()
    scenes = []
    try:
        for scene in tqdm(range(eval_cfg.scenes), desc="graspability", unit="scene", disable=not progress):
            obs, _ = env.reset(seed=eval_cfg.seed + scene)
            objects = env.unwrapped.privileged_objects()
            records = load_label_records(labels_dir, [o.name for o in objects])
            q0 = np.asarray(obs["robot_qpos"], dtype=float)[:7]

            def reachable(g: Grasp, q0: np.ndarray = q0) -> bool:
                return planner.reachable(g, q0) is not None

            flags = scene_graspability(objects, records, reachable, config)
            scenes.append({"scene": scene, "objects": [dict(asdict(f), graspable=f.graspable) for f in flags]})
    finally:
        env.close()
    flags = [o for s in scenes for o in s["objects"]]
    return {
        "labels_dir": str(labels_dir),
        "config": asdict(config),
        "scenes": scenes,
        "graspable": sum(o["graspable"] for o in flags),
        "objects": len(flags),
    }


@dataclass(frozen=True)
class GraspabilityRunConfig:
    """Which scenes ``zerograsp-graspability`` tests (the scenes of ``zerograsp-compare``).

    Attributes:
        labels: Dataset folder with the objects' label records (objects/<name>.npz); required.
        objects: test / val / train (a split of the object library), builtin or a folder of
            mesh files.
        scenes: Number of scenes (scene i uses seed seed + i).
        seed: Seed of scene 0.
        objects_per_scene: Objects per scene, MIN-MAX inclusive.
        object_scale: keep or normalize; only used for a folder (library objects are metric).
        width, height: Camera image size [px].
        workers: Processes for the CoACD decompositions of a library split not prepared yet.
    """

    labels: str | None = None
    objects: str = "test"
    scenes: int = 20
    seed: int = 0
    objects_per_scene: tuple[int, int] = (3, 4)
    object_scale: str = "keep"
    width: int = 640
    height: int = 480
    workers: int = 2

    def __post_init__(self) -> None:
        if not self.labels:
            raise ZeroGraspError("labels: a dataset folder with objects/<name>.npz label records is required "
                                 "(--labels DIR)")
        object.__setattr__(self, "objects_per_scene", tuple(self.objects_per_scene))
        check_run_fields(self)


def build_parser():
    """The ``zerograsp-graspability`` command line: every :class:`GraspabilityRunConfig`
    field, plus ``--json FILE.json`` and ``--quiet``."""
    p = config_parser(GraspabilityRunConfig, prog="zerograsp-graspability",
                      description="Which objects of the scenes a verified label grasp can pick (privileged).",
                      choices={"object_scale": OBJECT_SCALES})
    p.add_argument("--json", default=None, metavar="FILE.json", help="write the result here")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


@command
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    run = config_from_args(GraspabilityRunConfig, args)
    object_dir, scale, _ = resolve_objects(run.objects, run.object_scale, run.workers, progress=not args.quiet)
    eval_cfg = derive_config(EvalConfig, run, object_dir=object_dir, object_scale=scale, workers=1)
    result = graspability_for_scenes(eval_cfg, run.labels, progress=not args.quiet)
    for s in result["scenes"]:
        for o in s["objects"]:
            if not o["graspable"]:
                print(f"scene {s['scene']:3d}  {o['name']:24s} not graspable: {o['label_grasps']} verified, "
                      f"{o['free_grasps']} collision-free, reachable {o['reachable']}")
    print(f"{result['graspable']} of {result['objects']} objects graspable at the start of their scene")
    if args.json:
        write_json(args.json, result, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
