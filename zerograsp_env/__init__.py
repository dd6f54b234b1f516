"""ZeroGrasp-Sim pick cell: a MuJoCo Franka Panda picking objects from clutter.

Importing the package registers the gymnasium env ``ZeroGraspPick-v0``::

    import gymnasium as gym
    import zerograsp_env  # noqa: F401
    env = gym.make("ZeroGraspPick-v0", num_objects=(3, 4), render_mode="rgb_array")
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

__all__: list[str] = []
