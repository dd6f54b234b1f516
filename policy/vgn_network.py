"""The VGN network (Breyer et al., CoRL 2020) and strict loading of its published weights.

A fully convolutional 3D network on a TSDF of the 0.30 m workspace cube, (B, 1, 40, 40, 40):

* encoder: three stride-2 ``Conv3d`` (1->16 k5, 16->32 k3, 32->64 k3, padding k // 2, ReLU),
  40^3 -> 20^3 -> 10^3 -> 5^3;
* decoder: three ``Conv3d`` (64->64 k3, 64->32 k3, 32->16 k5, ReLU), each followed by nearest
  upsampling to 10^3, 20^3 and 40^3;
* three k5 heads on the 16-channel 40^3 features: quality (1, sigmoid), rotation (4, an
  L2-normalised quaternion in x, y, z, w order) and width (1, in voxel units).

The module names follow the published state dict (``encoder.conv1`` .. ``encoder.conv3``,
``decoder.conv1`` .. ``decoder.conv3``, ``conv_qual``, ``conv_rot``, ``conv_width``), so
:func:`load_vgn` loads it with ``strict=True``. The weights are not shipped with the project:
give their path to :class:`policy.vgn.VGNPolicy` or set :data:`WEIGHTS_ENV_VAR`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from zerograsp_env.errors import ZeroGraspError

__all__ = ["RESOLUTION", "WEIGHTS_ENV_VAR", "VGNNetwork", "VGNOutput", "load_vgn", "resolve_weights_path"]

#: Voxels per side of the input grid.
RESOLUTION = 40
#: Environment variable naming the weights file (a torch state dict, e.g. ``vgn_conv.pth``).
WEIGHTS_ENV_VAR = "ZEROGRASP_VGN_WEIGHTS"


class VGNOutput(NamedTuple):
    """The network's volumes for a batch of B grids.

    Attributes:
        quality: (B, 40, 40, 40) grasp quality in [0, 1].
        rotation: (B, 4, 40, 40, 40) unit quaternion (x, y, z, w) of the VGN grasp frame
            (z approach, y closing) in the workspace frame.
        width: (B, 40, 40, 40) opening [voxels].
    """

    quality: torch.Tensor
    rotation: torch.Tensor
    width: torch.Tensor


class _Encoder(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv3d(1, 16, 5, stride=2, padding=2)
        self.conv2 = nn.Conv3d(16, 32, 3, stride=2, padding=1)
        self.conv3 = nn.Conv3d(32, 64, 3, stride=2, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, 1, 40^3) -> (B, 64, 5^3)
        for conv in (self.conv1, self.conv2, self.conv3):
            x = F.relu(conv(x))
        return x


class _Decoder(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv3d(64, 64, 3, padding=1)
        self.conv2 = nn.Conv3d(64, 32, 3, padding=1)
        self.conv3 = nn.Conv3d(32, 16, 5, padding=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, 64, 5^3) -> (B, 16, 40^3)
        for conv, size in ((self.conv1, 10), (self.conv2, 20), (self.conv3, RESOLUTION)):
            x = F.interpolate(F.relu(conv(x)), size=size, mode="nearest")
        return x


class VGNNetwork(nn.Module):
    """VGN's ``ConvNet``; see the module docstring. ``forward(tsdf (B, 1, 40, 40, 40))``."""

    def __init__(self):
        super().__init__()
        self.encoder = _Encoder()
        self.decoder = _Decoder()
        self.conv_qual = nn.Conv3d(16, 1, 5, padding=2)
        self.conv_rot = nn.Conv3d(16, 4, 5, padding=2)
        self.conv_width = nn.Conv3d(16, 1, 5, padding=2)

    def forward(self, tsdf: torch.Tensor) -> VGNOutput:
        """Quality, rotation and width volumes of TSDF grids (values in [0, 1], 0.5 = surface).

        Raises:
            ValueError: ``tsdf`` is not (B, 1, 40, 40, 40).
        """
        if tsdf.ndim != 5 or tuple(tsdf.shape[1:]) != (1, RESOLUTION, RESOLUTION, RESOLUTION):
            raise ValueError(f"tsdf: expected shape (B, 1, {RESOLUTION}, {RESOLUTION}, {RESOLUTION}), "
                             f"found {tuple(tsdf.shape)}")
        features = self.decoder(self.encoder(tsdf))  # (B, 16, 40, 40, 40)
        quality = torch.sigmoid(self.conv_qual(features))[:, 0]
        rotation = F.normalize(self.conv_rot(features), dim=1)
        width = self.conv_width(features)[:, 0]
        return VGNOutput(quality, rotation, width)


def resolve_weights_path(path: str | os.PathLike | None = None) -> Path:
    """The weights file: ``path`` if given, else the :data:`WEIGHTS_ENV_VAR` environment variable.

    Raises:
        ZeroGraspError: Neither is set, or the file does not exist (the message names both
            ways of giving it).
    """
    how = (f"pass weights_path=... to VGNPolicy, set the environment variable {WEIGHTS_ENV_VAR}, or give "
           "--vgn-weights PATH to zerograsp-clutter-removal")
    source = "weights_path"
    if path is None or str(path) == "":
        path = os.environ.get(WEIGHTS_ENV_VAR) or None
        source = WEIGHTS_ENV_VAR
    if path is None:
        raise ZeroGraspError(f"VGN needs its weights (a torch state dict such as vgn_conv.pth), which are "
                             f"not shipped: {how}")
    resolved = Path(path).expanduser()
    if not resolved.is_file():
        raise ZeroGraspError(f"VGN weights file {str(resolved)!r} (from {source}) does not exist; {how}")
    return resolved


def load_vgn(path: str | os.PathLike) -> VGNNetwork:
    """Build :class:`VGNNetwork` from a state dict file, strictly (every key, every shape), on CPU.

    Raises:
        ZeroGraspError: The file is not a torch file, holds no state dict, or its keys or
            shapes differ from the network's (the message names the file and the keys).
    """
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types (pickle, zip, runtime) for a wrong file
        raise ZeroGraspError(f"VGN weights {str(path)!r}: not a loadable torch state dict ({type(exc).__name__}: "
                             f"{str(exc).splitlines()[0] if str(exc) else ''})") from exc
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ZeroGraspError(f"VGN weights {str(path)!r}: expected a state dict of tensors, found "
                             f"{type(state).__name__}")
    net = VGNNetwork()
    expected = net.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise ZeroGraspError(f"VGN weights {str(path)!r}: missing keys {missing}, unexpected keys {unexpected}")
    wrong = [f"{k}: expected {tuple(v.shape)}, found {tuple(state[k].shape)}"
             for k, v in expected.items() if tuple(state[k].shape) != tuple(v.shape)]
    if wrong:
        raise ZeroGraspError(f"VGN weights {str(path)!r}: wrong shapes: {'; '.join(wrong)}")
    net.load_state_dict({k: v.float() for k, v in state.items()}, strict=True)
    return net.eval()
