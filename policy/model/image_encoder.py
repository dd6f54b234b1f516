"""Image features unprojected into the input octree (paper Sec. 3.1, "image feature W").

The paper encodes the RGB image with an ImageNet-pretrained ResNeXt and unprojects the feature
map along the depth map into each object's input octree. No pretrained weights can be
downloaded here, so :class:`ImageEncoder` is a small CNN trained end to end with the rest of
the network: three stride-2 convolutions (a feature map at 1/8 of the image resolution,
receptive field 15 px) and a 1x1 projection to ``out_channels``.

Unprojection: every non-empty finest node of the input octree holds the mean of its observed
points; that point (camera frame) is projected with the intrinsics K (OpenCV convention,
pixel centres at integer coordinates, as ``zerograsp_env.camera.depth_to_points_camera``) and
the feature map is sampled bilinearly there. Empty nodes get zeros.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["ImageEncoder", "sample_image_features"]


class ImageEncoder(nn.Module):
    """(S, 3, H, W) rgb in [0, 1] -> (S, out_channels, ceil(H/8), ceil(W/8)) feature maps.

    Args:
        channels: Channels of the three stride-2 convolutions.
        out_channels: Feature size per pixel (the paper's D; 32 in the paper).
    """

    def __init__(self, channels: tuple[int, int, int], out_channels: int):
        super().__init__()
        layers, cin = [], 3
        for c in channels:
            layers += [nn.Conv2d(cin, c, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True)]
            cin = c
        layers.append(nn.Conv2d(cin, out_channels, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        if rgb.ndim != 4 or rgb.shape[1] != 3:
            raise ValueError(f"rgb: expected shape (S, 3, H, W), found {tuple(rgb.shape)}")
        return self.net(rgb)


def sample_image_features(feature_map: torch.Tensor, points_m: torch.Tensor, intrinsics: torch.Tensor,
                          image_size: tuple[int, int]) -> torch.Tensor:
    """Bilinear samples of one image's feature map at the projections of camera-frame points.

    Args:
        feature_map: (C, h, w) features covering the whole (H, W) image.
        points_m: (N, 3) points in the camera frame [m].
        intrinsics: (3, 3) K of the (H, W) image [px].
        image_size: (H, W) of the image the intrinsics refer to.

    Returns:
        (N, C) features; zeros for points behind the camera or projecting outside the image.
    """
    if points_m.ndim != 2 or points_m.shape[1] != 3:
        raise ValueError(f"points_m: expected shape (N, 3), found {tuple(points_m.shape)}")
    h, w = image_size
    K = intrinsics.to(points_m.dtype)
    x, y, z = points_m.unbind(1)
    front = z > 1e-6
    zs = torch.where(front, z, torch.ones_like(z))
    u = K[0, 0] * x / zs + K[0, 2]
    v = K[1, 1] * y / zs + K[1, 2]
    # pixel i covers [i - 0.5, i + 0.5]: grid_sample's [-1, 1] spans the image's outer edges
    grid = torch.stack([(2 * u + 1) / w - 1, (2 * v + 1) / h - 1], 1).to(feature_map.dtype)
    inside = front & (grid.abs() <= 1).all(1)
    grid = torch.where(inside[:, None], grid, torch.zeros_like(grid))
    out = F.grid_sample(feature_map[None], grid[None, :, None, :], mode="bilinear", align_corners=False)  # (1, C, N, 1)
    return out[0, :, :, 0].t() * inside[:, None].to(feature_map.dtype)
