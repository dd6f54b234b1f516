"""The ZeroGrasp network (octree CVAE + multi-object encoder + 3D occlusion fields) on ocnn.

Layers, each importing only those below it:
``config`` -> ``grasp_bins`` (binned heads, in-plane angle) -> ``octree_input`` (per-object
octrees, targets) -> ``occlusion`` / ``multi_object`` / ``cvae`` / ``image_encoder`` (blocks) -> ``network``
(:class:`ZeroGraspNet`) ; ``losses`` (needs ``config`` and ``grasp_bins``).

Typical use::

    cfg = get_config("zerograsp")
    net = ZeroGraspNet(cfg)
    batch = build_batch(scenes, cfg)                 # GraspSceneDataset items
    loss, terms = zerograsp_loss(net(batch), batch, cfg, step)
    objects = net.predict(scenes)[0]                 # per object numpy, camera frame
"""

from .config import CONFIGS, ModelConfig, config_names, get_config
from .cvae import OctreeCVAE, kl_divergence, reparameterize
from .image_encoder import ImageEncoder, sample_image_features
from .losses import kl_weight_at, zerograsp_loss
from .multi_object import MultiObjectEncoder, RotaryEmbedding3d
from .network import PREDICTED_FIELDS, Z_SOURCES, OctreeDecoder, OctreeEncoder, ZeroGraspNet
from .occlusion import OcclusionEncoder, occlusion_fields, occlusion_flags
from .octree_input import (
    OctreeBatch,
    SceneImage,
    build_batch,
    estimate_normals,
    node_centers_m,
)

__all__ = [
    "PREDICTED_FIELDS",
    "CONFIGS",
    "ImageEncoder",
    "Z_SOURCES",
    "ModelConfig",
    "MultiObjectEncoder",
    "OcclusionEncoder",
    "OctreeBatch",
    "OctreeCVAE",
    "OctreeDecoder",
    "OctreeEncoder",
    "RotaryEmbedding3d",
    "SceneImage",
    "ZeroGraspNet",
    "build_batch",
    "config_names",
    "estimate_normals",
    "get_config",
    "kl_divergence",
    "kl_weight_at",
    "node_centers_m",
    "occlusion_fields",
    "occlusion_flags",
    "reparameterize",
    "sample_image_features",
    "zerograsp_loss",
]
