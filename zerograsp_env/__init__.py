"""ZeroGrasp-Sim pick cell: a MuJoCo Franka Panda picking objects from clutter.

Importing the package registers the gymnasium envs ``ZeroGraspPick-v0`` and
``ZeroGraspClutterRemoval-v0`` (the VGN / GIGA clutter-removal benchmark)::

    import gymnasium as gym
    import zerograsp_env  # noqa: F401
    env = gym.make("ZeroGraspPick-v0", num_objects=(3, 4), render_mode="rgb_array")

This package is the bottom layer and imports no policy. One module per stage:

* robot: :mod:`.robot_description` (URDF, Pinocchio), :mod:`.robot` (MuJoCo servos, fingers,
  pads), :mod:`.hand` (the hand's measured box model, its collision check, gripper constants);
* scene: :mod:`.scene`, :mod:`.objects` (+ :mod:`.mesh_repair`, :mod:`.convex_decomposition`),
  :mod:`.builtin_objects`, :mod:`.object_pool`, :mod:`.clutter`, :mod:`.camera`;
* execution: :mod:`.simulation`, :mod:`.ik`, :mod:`.trajectory`, :mod:`.executor`,
  :mod:`.reachability`, :mod:`.grasp` (action and GraspNet conventions);
* the envs: :mod:`.protocol` (the paper's robot protocol and the clutter-removal round),
  :mod:`.pick_v0`, :mod:`.clutter_removal_v0` (+ :mod:`.clutter_removal_scenes`, :mod:`.hand_robot`,
  :mod:`.hand_execution`, :mod:`.urdf_objects`), :mod:`.physics_fingerprint` (a hash of the
  cell's physics that results and datasets are keyed on);
* the policy interface: :mod:`.policies` (Policy, PolicyOutput, the entry-point registry);
* recordings: :mod:`.recording`, :mod:`.recording_attempt`, :mod:`.drawing`;
* shared tools: :mod:`.cache` (content-hash cache, atomic writes), :mod:`.parallel` (the task
  pool), :mod:`.cli` (the command-line style), :mod:`.errors`.

Evaluation sits on top in :mod:`zerograsp_env.evaluation` (it imports :mod:`policy`).
"""

# Pinocchio must be loaded before CoACD: CoACD's shared library breaks urdfdom's number
# parsing ("Unable to parse component ... to a double") when it is loaded first.
import pinocchio as _pinocchio  # noqa: F401  (import order matters, see above)
from gymnasium.envs.registration import register

register(
    id="ZeroGraspPick-v0",
    entry_point="zerograsp_env.pick_v0:ZeroGraspPickEnv",
    max_episode_steps=40,
)
register(
    id="ZeroGraspClutterRemoval-v0",
    entry_point="zerograsp_env.clutter_removal_v0:ZeroGraspClutterRemovalEnv",
    max_episode_steps=20,
)

__all__: list[str] = []
