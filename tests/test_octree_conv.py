"""The gather path of the octree convolution (policy.model.octree_conv) against ocnn's own."""

import copy

import numpy as np
import ocnn
import pytest
import torch
from ocnn.octree import Octree, Points

from policy.model import ZeroGraspNet, get_config
from policy.model.octree_conv import GatherOctreeConv, GatherOctreeDeconv, use_gather_convs


def random_octree(seed: int, depth: int = 5, full_depth: int = 2) -> Octree:
    """Two merged octrees of random points on spheres (empty nodes and missing neighbours)."""
    rng = np.random.default_rng(seed)
    trees = []
    for _ in range(2):
        p = rng.normal(size=(800, 3))
        p = 0.7 * p / np.linalg.norm(p, axis=1, keepdims=True) + rng.normal(0, 0.05, (1, 3))
        pts = Points(torch.from_numpy(np.clip(p, -0.99, 0.99).astype(np.float32)))
        o = Octree(depth, full_depth, batch_size=1)
        o.build_octree(pts)
        trees.append(o)
    octree = ocnn.octree.merge_octrees(trees)
    octree.construct_all_neigh()
    return octree


def _assert_same_as_ocnn(ref, fast_class, octree: Octree, depth: int) -> torch.Tensor:
    """``ref`` and a copy switched to ``fast_class`` give the same output and (input, weight,
    bias) gradients on the same float64 data at ``depth``; returns the output."""
    torch.nn.init.normal_(ref.bias)
    fast = copy.deepcopy(ref)
    fast.__class__ = fast_class
    n = octree.nnum_nempty[depth] if ref.nempty else octree.nnum[depth]
    data = torch.randn(int(n), ref.in_channels, dtype=torch.float64)
    outs, grads = [], []
    for conv in (ref, fast):
        conv.double()
        x = data.clone().requires_grad_(True)
        y = conv(x, octree, depth)
        (y * torch.linspace(-1, 1, y.numel(), dtype=y.dtype).view_as(y)).sum().backward()
        outs.append(y.detach())
        grads.append((x.grad, conv.weights.grad, conv.bias.grad))
        conv.zero_grad()
    assert outs[0].shape == outs[1].shape
    torch.testing.assert_close(outs[1], outs[0], rtol=1e-12, atol=1e-12)
    for g_fast, g_ref in zip(grads[1], grads[0]):
        torch.testing.assert_close(g_fast, g_ref, rtol=1e-10, atol=1e-10)
    return outs[1]


@pytest.mark.parametrize("kernel_size, stride, nempty", [([3], 1, False), ([3], 1, True), ([2], 2, False), ([3, 1, 1], 1, False)])
def test_gather_matches_ocnn_forward_and_backward(kernel_size, stride, nempty):
    octree = random_octree(0)
    torch.manual_seed(0)
    ref = ocnn.nn.OctreeConv(5, 7, kernel_size, stride, nempty=nempty, use_bias=True)
    _assert_same_as_ocnn(ref, GatherOctreeConv, octree, octree.depth)


@pytest.mark.parametrize("kernel_size, nempty", [([2], False), ([2], True), ([3], False)])
def test_deconv_copy_matches_ocnn_forward_and_backward(kernel_size, nempty):
    """Kernel 2, stride 2 (the decoder's upsampling) by index_copy; other kernels fall back."""
    octree = random_octree(1)
    depth = octree.depth - 1
    torch.manual_seed(1)
    ref = ocnn.nn.OctreeDeconv(6, 4, kernel_size, 2, nempty=nempty, use_bias=True)
    out = _assert_same_as_ocnn(ref, GatherOctreeDeconv, octree, depth)
    assert out.shape[0] == (octree.nnum_nempty if nempty else octree.nnum)[depth + 1]


def test_the_network_uses_the_gather_paths():
    net = ZeroGraspNet(get_config("octree-unet"))
    kinds = {type(m) for m in net.modules()}
    assert GatherOctreeConv in kinds and ocnn.nn.OctreeConv not in kinds
    assert GatherOctreeDeconv in kinds and ocnn.nn.OctreeDeconv not in kinds
    plain = copy.deepcopy(net)
    for m in plain.modules():
        if type(m) in (GatherOctreeConv, GatherOctreeDeconv):
            m.__class__ = m.__class__.__mro__[1]  # the ocnn class
    assert use_gather_convs(plain) == sum(type(m) in (GatherOctreeConv, GatherOctreeDeconv) for m in net.modules())
    assert list(plain.state_dict()) == list(net.state_dict())
