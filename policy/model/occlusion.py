"""3D occlusion fields (paper Sec. 3.2) and their small 3-D CNN encoder.

Every latent node (an axis-aligned cube of edge ``node_size_m`` in the camera frame) is split
into B x B x B blocks; each block centre is projected into the image with the intrinsics K
(pixel = round(K [X/Z, Y/Z, 1]), OpenCV convention: pixel centres at integer coordinates, as in
``zerograsp_env.camera.depth_to_points_camera``) and tested against the observed depth:

* ``o_self``  = 1 if the block lies behind the observed surface (Z > depth(u, v) + margin) and
  the pixel belongs to the node's own object (segmentation == own label);
* ``o_inter`` = 1 if it lies behind the observed surface and the pixel belongs to another object
  (segmentation != own label and != 0).

Blocks in front of the camera plane (Z <= 0), projecting outside the image or onto a pixel
without depth (0) get 0 for both. Block (i, j, k) of a node is offset along the camera x, y, z
axes, so the field is a (2, B, B, B) volume in (x, y, z) order.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["OcclusionEncoder", "block_centers_m", "occlusion_fields", "occlusion_flags"]


def block_centers_m(node_centers_m: torch.Tensor, node_size_m: float, blocks: int) -> torch.Tensor:
    """Centres of the B^3 blocks of each node.

    Args:
        node_centers_m: (N, 3) node centres in the camera frame [m].
        node_size_m: Node edge [m].
        blocks: B, blocks per axis.

    Returns:
        (N, B, B, B, 3) block centres [m], block (i, j, k) offset along x, y, z.
    """
    offs = (torch.arange(blocks, dtype=node_centers_m.dtype, device=node_centers_m.device) + 0.5) / blocks - 0.5
    grid = torch.stack(torch.meshgrid(offs, offs, offs, indexing="ij"), -1) * node_size_m  # (B, B, B, 3)
    return node_centers_m[:, None, None, None, :] + grid


def occlusion_flags(points_m: torch.Tensor, own_label: torch.Tensor, depth_m: torch.Tensor, segmentation: torch.Tensor,
                    intrinsics: torch.Tensor, margin_m: float) -> torch.Tensor:
    """Self / inter-object occlusion flags of query points of one image.

    Args:
        points_m: (N, M, 3) query points in the camera frame [m] (M points per node).
        own_label: (N,) segmentation label of each node's object.
        depth_m: (H, W) observed z-depth [m], 0 = unknown.
        segmentation: (H, W) instance labels, 0 = background.
        intrinsics: (3, 3) K.
        margin_m: Depth margin [m].

    Returns:
        (N, 2, M) float flags [o_self, o_inter] (dtype of ``points_m``).
    """
    if points_m.ndim != 3 or points_m.shape[-1] != 3:
        raise ValueError(f"points_m: expected shape (N, M, 3), found {tuple(points_m.shape)}")
    h, w = depth_m.shape
    K = intrinsics.to(points_m.dtype)
    x, y, z = points_m.unbind(-1)  # (N, M)
    front = z > 0
    zs = torch.where(front, z, torch.ones_like(z))
    u = torch.floor(K[0, 0] * x / zs + K[0, 2] + 0.5)
    v = torch.floor(K[1, 1] * y / zs + K[1, 2] + 0.5)
    inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    pix = torch.where(inside, v.clamp(0, h - 1).long() * w + u.clamp(0, w - 1).long(), torch.zeros_like(u, dtype=torch.long))
    d = depth_m.reshape(-1).to(points_m.dtype)[pix]  # (N, M)
    lab = segmentation.reshape(-1)[pix]
    behind = inside & (d > 0) & (z > d + margin_m)
    own = own_label.to(lab.dtype)[:, None]
    o_self = behind & (lab == own)
    o_inter = behind & (lab != own) & (lab != 0)
    return torch.stack([o_self, o_inter], 1).to(points_m.dtype)


def occlusion_fields(node_centers_m: torch.Tensor, node_size_m: float, own_label: torch.Tensor, depth_m: torch.Tensor,
                     segmentation: torch.Tensor, intrinsics: torch.Tensor, blocks: int, margin_m: float) -> torch.Tensor:
    """3D occlusion fields of the nodes of one image (see the module docstring).

    The values of :func:`occlusion_flags` at the :func:`block_centers_m` of the nodes, computed
    without the (N, B^3, 3) block centres: the blocks of a node form an axis-aligned grid, so a
    block's pixel column u depends on its x and z offsets only and its row v on its y and z
    offsets only; both are projected on (N, B, B) and only the image look-up and the depth test
    run per block (the same float operations per block, hence the same flags).

    Args:
        node_centers_m: (N, 3) node centres in the camera frame [m].
        node_size_m: Node edge [m].
        own_label: (N,) segmentation label of each node's object.
        depth_m, segmentation, intrinsics: The image (see :func:`occlusion_flags`).
        blocks: B.
        margin_m: Depth margin [m].

    Returns:
        (N, 2, B, B, B) float fields [o_self, o_inter] (dtype of ``node_centers_m``).
    """
    n, dtype = node_centers_m.shape[0], node_centers_m.dtype
    h, w = depth_m.shape
    K = intrinsics.to(dtype)
    offs = ((torch.arange(blocks, dtype=dtype, device=node_centers_m.device) + 0.5) / blocks - 0.5) * node_size_m
    x, y, z = (node_centers_m[:, a, None] + offs for a in range(3))  # (N, B) block coordinates along each axis
    front = z > 0
    zs = torch.where(front, z, torch.ones_like(z))[:, None, :]  # (N, 1, B_k)
    u = torch.floor(K[0, 0] * x[:, :, None] / zs + K[0, 2] + 0.5)  # (N, B_i, B_k)
    v = torch.floor(K[1, 1] * y[:, :, None] / zs + K[1, 2] + 0.5)  # (N, B_j, B_k)
    in_u = front[:, None, :] & (u >= 0) & (u < w)
    in_v = (v >= 0) & (v < h)
    inside = in_u[:, :, None, :] & in_v[:, None, :, :]  # (N, B_i, B_j, B_k)
    # outside blocks read a clamped pixel: ``inside`` clears them below
    pix = v.clamp(0, h - 1).long()[:, None, :, :] * w + u.clamp(0, w - 1).long()[:, :, None, :]
    d = depth_m.reshape(-1).to(dtype)[pix]
    lab = segmentation.reshape(-1)[pix]
    behind = inside & (d > 0) & (z[:, None, None, :] > d + margin_m)
    own = own_label.to(lab.dtype)[:, None, None, None]
    out = node_centers_m.new_empty(n, 2, blocks, blocks, blocks)
    out[:, 0] = behind & (lab == own)
    out[:, 1] = behind & (lab != own) & (lab != 0)
    return out


class OcclusionEncoder(nn.Module):
    """Three stride-2 Conv3d layers: (N, 2, B, B, B) fields -> (N, out_channels) features.

    Args:
        channels: Channels of the first two layers.
        out_channels: Output feature size (the third layer).
    """

    def __init__(self, channels: tuple[int, int], out_channels: int):
        super().__init__()
        c1, c2 = channels
        self.net = nn.Sequential(
            nn.Conv3d(2, c1, 3, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.Conv3d(c1, c2, 3, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.Conv3d(c2, out_channels, 3, stride=2, padding=1),
            nn.AdaptiveAvgPool3d(1),  # B = 8: already 1^3; B != 8: average the rest
        )

    def forward(self, fields: torch.Tensor) -> torch.Tensor:
        return self.net(fields).flatten(1)  # (N, out_channels)
