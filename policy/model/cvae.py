"""Octree CVAE parts (paper Sec. 3.2): prior P(z | x), posterior E(z | x, y), KL, sampling.

Both distributions are diagonal Gaussians over one code z (``z_dim``) per object:

* prior: MLP of the object's latent features x averaged over its latent nodes;
* posterior: MLP of the same pooled features concatenated with a code of the ground-truth
  octree y (:class:`TargetEncoder`, a light octree encoder of the complete surface and its
  grasps: normals, local coordinates and the grasp targets at the finest level
  (:func:`~policy.model.octree_input.target_features`), stride-2 octree convolutions down to
  the latent level, average pool per object).

Training samples z from the posterior (reparameterisation) and minimises KL(E || P); inference
uses the prior (its mean by default, or samples).
"""

from __future__ import annotations

import ocnn
import torch
from ocnn.octree import Octree
from torch import nn

from .config import ModelConfig
from .octree_input import TARGET_CHANNELS, target_features

__all__ = ["GaussianHead", "OctreeCVAE", "TargetEncoder", "kl_divergence", "reparameterize"]

#: logvar is clamped to this range for numerical safety.
_LOGVAR_RANGE = (-10.0, 10.0)


class TargetEncoder(nn.Module):
    """Ground-truth octree -> (O, target_channel(latent_depth)) code per object."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.depth, self.latent_depth = config.depth, config.latent_depth
        c = config.target_channel
        self.conv1 = ocnn.modules.OctreeConvBnRelu(TARGET_CHANNELS, c(self.depth))
        self.down = nn.ModuleList([
            ocnn.modules.OctreeConvBnRelu(c(d), c(d - 1), kernel_size=[2], stride=2)
            for d in range(self.depth, self.latent_depth, -1)
        ])
        self.out_channels = c(self.latent_depth)

    def forward(self, data: torch.Tensor, octree: Octree, depth: int) -> torch.Tensor:
        """data (nnum[depth], TARGET_CHANNELS) feature of ``octree`` at level ``depth`` -> (O, C)."""
        x = self.conv1(data, octree, depth)
        for i, d in enumerate(range(depth, self.latent_depth, -1)):
            x = self.down[i](x, octree, d)  # level d -> d - 1
        return ocnn.nn.octree_global_pool(x, octree, self.latent_depth)

    def encode(self, octree: Octree, targets: dict) -> torch.Tensor:
        """(O, C) code of a target octree and its targets built by :mod:`policy.model.octree_input`."""
        return self(target_features(octree, targets, self.depth), octree, self.depth)


class GaussianHead(nn.Module):
    """MLP -> (mu, logvar), each (O, z_dim)."""

    def __init__(self, in_channels: int, hidden: int, z_dim: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(in_channels, hidden), nn.GELU(), nn.Linear(hidden, 2 * z_dim))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, logvar = self.net(x).chunk(2, dim=1)
        return mu, logvar.clamp(*_LOGVAR_RANGE)


class OctreeCVAE(nn.Module):
    """Prior and posterior over z given the latent features of the input (and the target).

    Args:
        latent_channels: Channels of the latent features C.
        config: Model configuration (z_dim, target encoder channels).
    """

    def __init__(self, latent_channels: int, config: ModelConfig):
        super().__init__()
        self.z_dim = config.z_dim
        self.prior = GaussianHead(latent_channels, latent_channels, config.z_dim)
        self.target_encoder = TargetEncoder(config)
        self.posterior = GaussianHead(latent_channels + self.target_encoder.out_channels, latent_channels, config.z_dim)

    def prior_dist(self, data: torch.Tensor, octree: Octree, depth: int) -> tuple[torch.Tensor, torch.Tensor]:
        """P(z | x): data (nnum[depth], C) latent features of ``octree`` -> mu, logvar (O, z)."""
        return self.prior(ocnn.nn.octree_global_pool(data, octree, depth))

    def posterior_dist(self, data: torch.Tensor, octree: Octree, depth: int, octree_gt: Octree,
                       targets: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """E(z | x, y): latent features, the target octree and its targets -> mu, logvar (O, z)."""
        pooled = ocnn.nn.octree_global_pool(data, octree, depth)
        return self.posterior(torch.cat([pooled, self.target_encoder.encode(octree_gt, targets)], 1))


def kl_divergence(mu_q: torch.Tensor, logvar_q: torch.Tensor, mu_p: torch.Tensor, logvar_p: torch.Tensor) -> torch.Tensor:
    """KL(q || p) of diagonal Gaussians per z dimension: (O, z) x 4 -> (O, z) (torch.distributions)."""
    q = torch.distributions.Normal(mu_q, (0.5 * logvar_q).exp())
    p = torch.distributions.Normal(mu_p, (0.5 * logvar_p).exp())
    return torch.distributions.kl_divergence(q, p)


def reparameterize(mu: torch.Tensor, logvar: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """z = mu + sigma * eps, eps ~ N(0, I) (differentiable in mu and logvar)."""
    eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
    return mu + (0.5 * logvar).exp() * eps
