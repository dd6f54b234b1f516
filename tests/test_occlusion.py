"""3D occlusion fields: the vectorised fields against a brute-force loop, and the encoder."""

import math

import numpy as np
import pytest
import torch

from policy.model.occlusion import (
    OcclusionEncoder,
    block_centers_m,
    occlusion_fields,
    occlusion_flags,
)


def _reference_fields(node_centers, node_size, own_labels, depth, seg, K, blocks, margin):
    """Brute force: one block at a time, plain Python floats."""
    h, w = depth.shape
    out = np.zeros((len(node_centers), 2, blocks, blocks, blocks))
    for n, (c, own) in enumerate(zip(node_centers, own_labels)):
        for i in range(blocks):
            for j in range(blocks):
                for k in range(blocks):
                    x = float(c[0]) + ((i + 0.5) / blocks - 0.5) * node_size
                    y = float(c[1]) + ((j + 0.5) / blocks - 0.5) * node_size
                    z = float(c[2]) + ((k + 0.5) / blocks - 0.5) * node_size
                    if z <= 0:
                        continue
                    u = math.floor(float(K[0, 0]) * x / z + float(K[0, 2]) + 0.5)
                    v = math.floor(float(K[1, 1]) * y / z + float(K[1, 2]) + 0.5)
                    if not (0 <= u < w and 0 <= v < h):
                        continue
                    d = float(depth[v, u])
                    if d <= 0 or not z > d + margin:
                        continue
                    lab = int(seg[v, u])
                    out[n, 0, i, j, k] = float(lab == own)
                    out[n, 1, i, j, k] = float(lab != own and lab != 0)
    return out


@pytest.fixture()
def small_case():
    """A 10 x 12 image with two objects (labels 1, 2), background 0, holes, and 6 nodes."""
    rng = np.random.default_rng(3)
    h, w = 10, 12
    seg = np.zeros((h, w), np.int64)
    seg[2:8, 1:6] = 1
    seg[3:9, 5:11] = 2  # overlaps object 1: object 2 is in front there
    depth = np.where(seg == 1, 0.55, 0.0) + np.where(seg == 2, 0.50, 0.0)
    depth[seg == 0] = 0.9  # table / background
    depth = (depth + rng.uniform(-0.02, 0.02, depth.shape)).astype(np.float32)
    depth[0, :3] = 0.0  # no depth
    depth[5, 3] = 0.0  # a hole behind which node 0 lies
    K = np.array([[10.0, 0.0, 5.5], [0.0, 10.0, 4.5], [0.0, 0.0, 1.0]])
    centers = np.array([
        [-0.10, 0.00, 0.60],  # behind object 1
        [0.10, 0.05, 0.62],  # behind object 2
        [0.00, 0.02, 0.52],  # straddles both masks and depths
        [0.33, 0.20, 0.62],  # projects partly outside the image
        [0.00, 0.00, 0.02],  # partly behind the camera plane
        [-0.30, -0.25, 0.58],  # top-left corner, holes
    ])
    own = np.array([1, 2, 1, 2, 1, 2])
    return centers, 0.12, own, depth, seg, K


def test_fields_equal_brute_force(small_case):
    centers, size, own, depth, seg, K = small_case
    blocks, margin = 4, 0.01
    ref = _reference_fields(centers, size, own, depth, seg, K, blocks, margin)
    got = occlusion_fields(torch.tensor(centers), size, torch.tensor(own), torch.from_numpy(depth), torch.from_numpy(seg),
                           torch.tensor(K), blocks, margin)
    assert got.shape == (len(centers), 2, blocks, blocks, blocks)
    np.testing.assert_array_equal(got.numpy(), ref)
    # the case exercises every branch: both flags set somewhere, and empty nodes
    assert ref[:, 0].sum() > 0 and ref[:, 1].sum() > 0
    assert 0 < ref[3, 0].sum() < blocks ** 3  # partly outside the image
    assert ref[0, 0].sum() + ref[0, 1].sum() < blocks ** 3  # partly behind a hole


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fields_equal_the_flags_of_the_block_centres(dtype):
    """occlusion_fields (projected per axis) gives exactly the flags of occlusion_flags at every
    block centre: random nodes in front of, around and behind the camera plane, partly outside
    the image, on a random depth image with holes and labels."""
    rng = np.random.default_rng(7)
    h, w = 48, 64
    depth = torch.from_numpy(np.where(rng.random((h, w)) < 0.1, 0.0, rng.uniform(0.3, 0.9, (h, w))).astype(np.float32))
    seg = torch.from_numpy(rng.integers(0, 4, (h, w)))
    K = torch.tensor([[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
    centers = torch.from_numpy(np.c_[rng.uniform(-0.6, 0.6, (300, 2)), rng.uniform(-0.1, 1.0, 300)]).to(dtype)
    own = torch.from_numpy(rng.integers(1, 4, 300))
    for blocks, size in ((8, 0.08), (3, 0.05)):
        pts = block_centers_m(centers, size, blocks).reshape(len(centers), -1, 3)
        ref = occlusion_flags(pts, own, depth, seg, K, 0.01).reshape(len(centers), 2, blocks, blocks, blocks)
        got = occlusion_fields(centers, size, own, depth, seg, K, blocks, 0.01)
        assert got.dtype == ref.dtype == dtype
        assert torch.equal(got, ref)
        assert 0 < ref[:, 0].sum() and 0 < ref[:, 1].sum() and ref.sum() < ref.numel() / 2


def test_flags_of_hand_made_points():
    depth = torch.full((4, 4), 0.5)
    depth[0, 0] = 0.0
    seg = torch.tensor([[1, 1, 2, 2]] * 4)
    K = torch.tensor([[4.0, 0.0, 1.5], [0.0, 4.0, 1.5], [0.0, 0.0, 1.0]])
    # pixel (u, v) at depth z: x = (u - 1.5) z / 4
    def at(u, v, z):
        return [(u - 1.5) * z / 4, (v - 1.5) * z / 4, z]
    pts = torch.tensor([[at(0, 1, 0.7), at(3, 1, 0.7), at(0, 1, 0.3), at(0, 0, 0.7), at(9, 1, 0.7), [0.0, 0.0, -0.2]]])
    flags = occlusion_flags(pts, torch.tensor([1]), depth, seg, K, margin_m=0.01)[0]  # (2, 6)
    assert flags[:, 0].tolist() == [1, 0]  # behind own mask
    assert flags[:, 1].tolist() == [0, 1]  # behind another object's mask
    assert flags[:, 2:].sum() == 0  # in front / no depth / outside / behind the camera


def test_block_centers_tile_the_node():
    c = block_centers_m(torch.tensor([[0.0, 0.0, 1.0]]), 0.08, 8)[0]  # (8, 8, 8, 3)
    assert torch.allclose(c.mean((0, 1, 2)), torch.tensor([0.0, 0.0, 1.0]), atol=1e-7)
    assert torch.allclose(c[1, 0, 0] - c[0, 0, 0], torch.tensor([0.01, 0.0, 0.0]))
    assert c[..., 2].max() == pytest.approx(1.035)


@pytest.mark.parametrize("blocks", [4, 8])
def test_encoder_shape(blocks):
    enc = OcclusionEncoder((4, 8), 16)
    out = enc(torch.rand(5, 2, blocks, blocks, blocks).round())
    assert out.shape == (5, 16)


def test_flags_reject_bad_shape():
    with pytest.raises(ValueError, match="expected shape"):
        occlusion_flags(torch.zeros(4, 3), torch.zeros(4), torch.zeros(2, 2), torch.zeros(2, 2), torch.eye(3), 0.0)
