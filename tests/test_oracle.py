"""The oracle's sampler on the true meshes: tall objects are grasped near their top."""

import numpy as np
import trimesh

from policy.oracle import OraclePolicy
from zerograsp_env.hand_execution import FloatingHandExecutor, FloatingHandSimulation
from zerograsp_env.objects import ObjectAsset
from zerograsp_env.pick_v0 import PrivilegedObject


def _box(extents_m, density=300.0) -> ObjectAsset:
    mesh = trimesh.creation.box(extents_m)

    def ro(a):
        a = np.array(a, dtype=float)
        a.setflags(write=False)
        return a

    mass = density * float(np.prod(extents_m))
    return ObjectAsset(name="tall_box", vertices_m=ro(mesh.vertices), faces=np.array(mesh.faces, dtype=np.int32),
                       hulls_m=(ro(mesh.vertices),), mass_kg=mass, inertia_kg_m2=ro(mesh.moment_inertia * mass),
                       rgba=ro([0.2, 0.5, 0.8, 1.0]), source="test:tall_box")


def test_a_tall_box_is_grasped_near_its_top_and_the_hand_picks_it():
    asset = _box([0.05, 0.12, 0.20])  # standing: 20 cm tall, 5 cm across its narrow side
    sim = FloatingHandSimulation([asset])
    sim.set_object_pose(0, [0.5, 0.0, 0.10], [1.0, 0.0, 0.0, 0.0])
    sim.step(50)
    truth = [PrivilegedObject(1, asset.name, asset, sim.object_pose(0))]
    obs = {"robot_qpos": np.zeros(9), "robot": "hand"}
    grasp = OraclePolicy(seed=0).act(obs, truth).grasp
    assert grasp is not None
    # the hand fits only near the top (the pair centres lie anywhere up the box)
    assert 0.20 - 0.04 <= grasp.position_world_m[2] <= 0.20
    assert abs(grasp.closing_world[0]) > 0.9  # across the 5 cm side
    result = FloatingHandExecutor().execute(sim, grasp)
    assert result.success and result.grasped_object == 0 and result.reached_grasp
