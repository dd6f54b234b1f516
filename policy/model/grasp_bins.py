"""Binned grasp attributes: the paper classifies quality, in-plane angle, width and depth over bins.

* A scalar in ``[0, 1]`` (quality; width / ``width_scale_m``; depth / ``depth_scale_m``) falls
  into one of ``n`` equal bins (:func:`value_to_bin`); the network's value is the expectation of
  the bin centres under its softmax (:func:`expected_value`), so it stays continuous.
* The in-plane angle of a grasp is the angle of its closing direction ``y`` about its approach
  ``x``, measured from a reference direction that depends on ``x`` only: the camera's image x
  axis ``e = (1, 0, 0)`` projected onto the plane orthogonal to ``x`` (:func:`reference_axis`).
  A parallel gripper turned by 180 deg about its approach is the same grasp, so the angle lives
  in ``[0, pi)`` rad (:func:`inplane_angle`, :func:`closing_from_angle`). The reference is
  undefined for an approach along the image x axis (a sideways approach parallel to the image
  plane, rare from a camera above the table); ``e = (0, 1, 0)`` is used there.

Everything is in the CAMERA frame (OpenCV axes); directions are unit (N, 3) tensors.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

__all__ = ["bin_centers", "closing_from_angle", "expected_value", "inplane_angle", "reference_axis", "value_to_bin"]


def bin_centers(n: int, device=None) -> torch.Tensor:
    """(n,) centres of ``n`` equal bins of ``[0, 1]``."""
    return (torch.arange(n, device=device, dtype=torch.float32) + 0.5) / n


def value_to_bin(value: torch.Tensor, n: int) -> torch.Tensor:
    """(N,) int64 bin index of values in ``[0, 1]`` (clipped) among ``n`` equal bins."""
    return (value.clamp(0.0, 1.0) * n).long().clamp(max=n - 1)


def expected_value(logits: torch.Tensor) -> torch.Tensor:
    """(N,) expectation in ``[0, 1]`` of the bin centres under ``softmax(logits)`` (N, n)."""
    return logits.softmax(1) @ bin_centers(logits.shape[1], logits.device)


def reference_axis(approach: torch.Tensor) -> torch.Tensor:
    """(N, 3) unit direction orthogonal to ``approach`` (N, 3): the angle's zero (module docstring)."""
    e = torch.zeros_like(approach)
    e[:, 0] = 1.0
    along = approach[:, 0].abs() > 0.99  # approach along the image x axis: use the image y axis
    e[along] = torch.tensor([0.0, 1.0, 0.0], dtype=approach.dtype, device=approach.device)
    return F.normalize(e - (e * approach).sum(1, keepdim=True) * approach, dim=1)


def inplane_angle(approach: torch.Tensor, closing: torch.Tensor) -> torch.Tensor:
    """(N,) angle [rad] in ``[0, pi)`` of ``closing`` about ``approach`` from :func:`reference_axis`."""
    r0 = reference_axis(approach)
    r1 = torch.cross(approach, r0, dim=1)
    return torch.atan2((closing * r1).sum(1), (closing * r0).sum(1)).remainder(math.pi)


def closing_from_angle(approach: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """(N, 3) unit closing direction at in-plane ``angle`` (N,) [rad] about ``approach`` (N, 3)."""
    r0 = reference_axis(approach)
    r1 = torch.cross(approach, r0, dim=1)
    return angle.cos()[:, None] * r0 + angle.sin()[:, None] * r1
