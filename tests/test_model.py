"""ZeroGraspNet on the "tiny" config: shapes, gradients, switchable parts, training, inference.

The scenes are synthetic (spheres in front of a pinhole camera, rendered analytically), in the
format of ``policy.data.dataset.GraspSceneDataset`` items.
"""

import dataclasses

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from policy.model import (
    CONFIGS,
    MultiObjectEncoder,
    ZeroGraspNet,
    build_batch,
    get_config,
    kl_divergence,
    kl_weight_at,
    node_centers_m,
    zerograsp_loss,
)
from policy.model.octree_input import estimate_normals
from zerograsp_env.errors import ZeroGraspError

H, W, F = 72, 96, 90.0


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Small tensors: one thread is fastest and leaves the other core alone."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def make_scene(rng: np.random.Generator, n_objects: int) -> dict:
    """Spheres (radius 3-5 cm) at about 0.6 m in front of the camera, side by side."""
    K = np.array([[F, 0.0, (W - 1) / 2], [0.0, F, (H - 1) / 2], [0.0, 0.0, 1.0]])
    xs = np.linspace(-0.1, 0.1, n_objects) if n_objects > 1 else np.zeros(1)
    centers = np.stack([xs + rng.uniform(-0.01, 0.01, n_objects), rng.uniform(-0.04, 0.04, n_objects),
                        rng.uniform(0.55, 0.65, n_objects)], 1)
    radii = rng.uniform(0.03, 0.05, n_objects)
    v, u = np.mgrid[0:H, 0:W]
    rays = np.stack([(u - K[0, 2]) / F, (v - K[1, 2]) / F, np.ones_like(u, dtype=float)], -1)  # z = 1
    depth = np.zeros((H, W))
    seg = np.zeros((H, W), np.uint8)
    for k, (c, r) in enumerate(zip(centers, radii)):  # |t d - c| = r, t = z
        a = (rays ** 2).sum(-1)
        b = (rays * c).sum(-1)
        disc = b ** 2 - a * ((c ** 2).sum() - r ** 2)
        t = (b - np.sqrt(np.clip(disc, 0, None))) / a
        hit = (disc > 0) & ((depth == 0) | (t < depth))
        depth[hit], seg[hit] = t[hit], k + 1
    objects = []
    for k, (c, r) in enumerate(zip(centers, radii)):
        mask = seg == k + 1
        z = depth[mask]
        pts = np.stack([(u[mask] - K[0, 2]) * z / F, (v[mask] - K[1, 2]) * z / F, z], 1)
        n = rng.normal(size=(600, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        labels = np.zeros((600, 13), np.float32)  # policy.data.scenes.POINT_LABEL_FIELDS
        valid = (n[:, 2] < 0.2) & (rng.random(600) < 0.7)
        side = np.cross(n, rng.normal(size=(600, 3)))
        side /= np.linalg.norm(side, axis=1, keepdims=True)
        labels[:, 0] = valid  # graspness
        labels[:, 1] = 1.0  # evidence
        labels[valid, 2] = rng.uniform(0.3, 1.0, valid.sum())  # best_score
        labels[valid, 3] = 0.9  # analytic quality
        labels[valid, 4:7] = -n[valid]
        labels[valid, 7:10] = side[valid]
        labels[valid, 10] = 0.02
        labels[valid, 11] = min(2 * r + 0.01, 0.08)
        labels[:, 12] = np.where(valid, 0.4, np.inf)
        objects.append({
            "object_id": f"sphere{k}", "label": k + 1,
            "partial_points": pts.astype(np.float32), "partial_colors": rng.random((len(pts), 3)).astype(np.float32),
            "surface_points": (c + r * n).astype(np.float32), "surface_normals": n.astype(np.float32),
            "point_labels": labels, "T_cam_object": np.eye(4),
        })
    rgb = (rng.random((H, W, 3)) * 255).astype(np.uint8)
    return {"rgb": rgb, "depth": depth.astype(np.float32), "segmentation": seg, "intrinsics": K, "cam_to_world": np.eye(4),
            "objects": objects}


@pytest.fixture(scope="module")
def scenes():
    rng = np.random.default_rng(0)
    return [make_scene(rng, 3), make_scene(rng, 2)]


@pytest.fixture(scope="module")
def cfg():
    return get_config("tiny")


@pytest.fixture(scope="module")
def batch(scenes, cfg):
    return build_batch(scenes, cfg)


@pytest.fixture(scope="module")
def trained(scenes, cfg, batch):
    """A tiny network overfitted for a few Adam steps on the two scenes (and its losses)."""
    torch.manual_seed(0)
    net = ZeroGraspNet(cfg)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for step in range(40):
        loss, _ = zerograsp_loss(net(batch), batch, cfg, step=step)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    return net.eval(), losses


def test_presets_and_errors():
    assert set(CONFIGS) == {"zerograsp", "octree-unet", "tiny", "zerograsp-image", "zerograsp-large", "zerograsp-no-cvae",
                            "zerograsp-no-multi-object", "zerograsp-no-occlusion"}
    full = get_config("zerograsp")
    # each ablation differs from the full model in exactly its one switch
    for name, flag, value in (("zerograsp-image", "use_image", True), ("zerograsp-no-cvae", "use_cvae", False),
                              ("zerograsp-no-multi-object", "use_multi_object", False),
                              ("zerograsp-no-occlusion", "use_occlusion", False)):
        assert get_config(name) == dataclasses.replace(full, **{flag: value}), name
    assert full.voxel_size_m() == pytest.approx(0.005) and full.voxel_size_m(full.latent_depth) == pytest.approx(0.08)
    with pytest.raises(ZeroGraspError, match="octree-unet"):
        get_config("zero-grasp")
    with pytest.raises(ZeroGraspError, match="Available fields"):
        get_config("tiny", chanels=(8, 8, 8, 8))
    with pytest.raises(ZeroGraspError, match="channels"):
        get_config("tiny", channels=(8, 8))
    # round trip through a checkpoint-style dict (tuples come back as lists)
    d = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(full).items()}
    assert type(full)(**d) == full


WEIGHTED_TERMS = ("occ", "normal", "sdf", "graspness", "quality", "angle", "width", "depth")


def test_each_loss_weight_scales_only_its_term(batch, cfg):
    """total = sum of weight x term: zeroing one weight removes exactly that term, doubling it
    adds it once more, and the unweighted terms do not depend on the weights."""
    torch.manual_seed(0)
    with torch.no_grad():
        pred = ZeroGraspNet(cfg)(batch)  # one prediction, scored under different weights
    total, terms = zerograsp_loss(pred, batch, cfg)
    for term in WEIGHTED_TERMS:
        w = getattr(cfg, f"{term}_weight")
        assert w > 0 and terms[term] > 0, term  # else the checks below prove nothing
        zero_total, zero_terms = zerograsp_loss(pred, batch, dataclasses.replace(cfg, **{f"{term}_weight": 0.0}))
        assert float(total - zero_total) == pytest.approx(w * float(terms[term]), rel=1e-4), term
        assert all(torch.equal(zero_terms[k], terms[k]) for k in terms if k != "total"), term
        double_total, _ = zerograsp_loss(pred, batch, dataclasses.replace(cfg, **{f"{term}_weight": 2 * w}))
        assert float(double_total - total) == pytest.approx(w * float(terms[term]), rel=1e-4), term
    no_weights = dataclasses.replace(cfg, kl_weight=0.0, **{f"{t}_weight": 0.0 for t in WEIGHTED_TERMS})
    assert float(zerograsp_loss(pred, batch, no_weights)[0]) == 0.0
    if "kl" in terms:  # the KL weight is annealed from 0 at step 0 to kl_weight
        assert float(total - zerograsp_loss(pred, batch, cfg, step=0)[0]) == pytest.approx(
            cfg.kl_weight * float(terms["kl_objective"]), rel=1e-4)
        assert float(terms["kl_objective"]) >= max(float(terms["kl"]), cfg.z_dim * cfg.kl_free_nats) - 1e-6
        assert 0 <= float(terms["kl_active_dims"]) <= cfg.z_dim


def test_kl_annealing_is_cyclical():
    """A ramp over kl_anneal_steps, the full weight to the end of the cycle, then again from 0."""
    cfg = get_config("tiny")  # ramp 10 steps, cycle 20
    w = [kl_weight_at(cfg, s) / cfg.kl_weight for s in (0, 5, 10, 19, 20, 25, 30)]
    assert w == pytest.approx([0.0, 0.5, 1.0, 1.0, 0.0, 0.5, 1.0])
    assert kl_weight_at(dataclasses.replace(cfg, kl_cycle_steps=0), 25) == cfg.kl_weight  # one ramp
    assert kl_weight_at(cfg, None) == cfg.kl_weight
    with pytest.raises(ZeroGraspError, match="kl_cycle_steps"):
        dataclasses.replace(cfg, kl_cycle_steps=5)


def test_batch_targets(batch, cfg, scenes):
    o = sum(len(s["objects"]) for s in scenes)
    assert batch.num_objects == o and batch.scene_index.tolist() == [0, 0, 0, 1, 1]
    assert batch.octree_in.batch_size == o and batch.octree_gt.batch_size == o
    lat = cfg.latent_depth
    assert batch.octree_in.nnum[lat] == o * 8 ** lat  # full latent grid
    tg = batch.targets
    m = int(batch.octree_gt.nnum_nempty[cfg.depth])
    assert tg["sdf"].shape == (m,) and tg["normal"].shape == (m, 3) and tg["closing"].shape == (m, 3)
    assert 0 < tg["graspness"].mean() < 1 and tg["graspness"].max() <= 1
    g = tg["graspness"] > 0
    assert torch.allclose(tg["approach"][g].norm(dim=1), torch.ones(int(g.sum())), atol=1e-5)
    assert (tg["approach"][g] * tg["closing"][g]).sum(1).abs().max() < 1e-5
    for d in range(lat, cfg.depth + 1):
        assert tg["occupancy"][d].shape == (batch.octree_gt.nnum[d],)
    # surface = voxel centre - n * sdf lies on the ground-truth surface (within sampling density)
    centers, _ = node_centers_m(batch.octree_gt, cfg.depth, batch.centers_m, batch.half_size_m, nempty=True)
    surf = centers - tg["normal"] * tg["sdf"][:, None] * cfg.voxel_size_m()
    gt = np.concatenate([obj["surface_points"] for s in scenes for obj in s["objects"]])
    dist, _ = cKDTree(gt).query(surf.numpy())
    assert np.median(dist) < 0.4 * cfg.voxel_size_m()


def test_estimated_normals_face_the_camera():
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.05, 0.05, (300, 2))
    pts = torch.tensor(np.c_[xy, 0.6 + 0.2 * xy[:, 0]], dtype=torch.float32)  # tilted plane
    n = estimate_normals(pts, 10)
    expected = torch.tensor([0.2, 0.0, -1.0]) / np.hypot(0.2, 1.0)
    assert torch.allclose(n, expected.expand_as(n), atol=1e-3)


def _plain_normals(points: np.ndarray, k: int) -> np.ndarray:
    """Reference of :func:`estimate_normals`: neighbours as (P, k, 3), numpy's mean and einsum."""
    from policy.model.octree_input import smallest_eigenvectors

    k = min(k, len(points))
    _, idx = cKDTree(points).query(points, k=k)
    nb = points[np.asarray(idx).reshape(len(points), k)]
    nb = nb - nb.mean(1, keepdims=True)
    n = smallest_eigenvectors(np.einsum("pki,pkj->pij", nb, nb))
    away = np.einsum("pi,pi->p", n, points) > 0
    n[away] = -n[away]
    return n.astype(np.float32)


def test_estimated_normals_equal_the_plain_formulation():
    """Bit for bit (zero signs too): random clouds, duplicated points, and planes at one depth on
    a pixel grid, whose centred neighbourhoods have exact zeros."""
    rng = np.random.default_rng(5)
    u, v = np.meshgrid(np.arange(-10, 10), np.arange(-10, 10))
    clouds = [
        rng.normal(size=(300, 3)) * 0.05 + [0, 0, 0.6],
        np.repeat(rng.normal(size=(40, 3)), 3, 0),
        np.round(rng.normal(size=(200, 3)), 1) + [0, 0, 2],
        np.c_[u.ravel() * 0.6 / F, v.ravel() * 0.6 / F, np.full(u.size, 0.6)],  # z = 0.6 exactly
        np.c_[rng.normal(size=(150, 2)), np.zeros(150)],
        rng.normal(size=(5, 3)),
    ]
    for pts in clouds:
        pts = pts.astype(np.float32).astype(np.float64)
        for k in (3, 10, 16):
            got = estimate_normals(torch.from_numpy(pts), k).numpy()
            ref = _plain_normals(pts, k)
            np.testing.assert_array_equal(got, ref)
            assert np.array_equal(np.signbit(got), np.signbit(ref))


def test_merged_neighbours_equal_ocnn(scenes, cfg):
    """The neighbours of the merged input and target octrees (by parent, with numpy) are those
    of ocnn's ``construct_all_neigh`` at every level, dtype included."""
    import ocnn

    from policy.model.octree_input import _merge, build_input_octree, build_target_octree, object_center_m

    octs_in, octs_gt = [], []
    for scene in scenes:
        for obj in scene["objects"]:
            c = object_center_m(obj["partial_points"])
            octs_in.append(build_input_octree(obj["partial_points"], obj["partial_colors"], c, cfg))
            octs_gt.append(build_target_octree(obj["surface_points"], obj["surface_normals"], None, c, cfg)[0])
    for octs in (octs_in, octs_gt, octs_in[:1]):
        got = _merge(octs)
        ref = ocnn.octree.merge_octrees(octs)
        ref.construct_all_neigh()
        assert got.depth == ref.depth > got.full_depth + 1
        for d in range(got.depth + 1):
            if ref.neighs[d] is None:
                assert got.neighs[d] is None
            else:
                assert got.neighs[d].dtype == ref.neighs[d].dtype and torch.equal(got.neighs[d], ref.neighs[d])


def test_grown_octree_neighbours_equal_ocnn(scenes, cfg):
    """The decoder's grown levels (a random split of every level, as the occupancy logits do)
    get the neighbours ocnn's ``octree_grow`` would construct, dtype included."""
    import copy

    from policy.model.octree_input import _merge, build_input_octree, grow_octree, object_center_m

    octs = [build_input_octree(o["partial_points"], o["partial_colors"], object_center_m(o["partial_points"]), cfg)
            for scene in scenes for o in scene["objects"]]
    gen = torch.Generator().manual_seed(0)
    got = _merge(octs)
    ref = copy.deepcopy(got)
    for d in range(cfg.latent_depth, cfg.depth):
        split = (torch.rand(int(got.nnum[d]), generator=gen) < 0.6).int()
        for o in (got, ref):
            o.octree_split(split, d)
        grow_octree(got, d + 1)
        ref.octree_grow(d + 1)
        assert got.neighs[d + 1].dtype == ref.neighs[d + 1].dtype and torch.equal(got.neighs[d + 1], ref.neighs[d + 1])
        assert int((got.neighs[d + 1] >= 0).sum()) > int(got.nnum[d + 1])  # nodes do have neighbours


def test_closed_form_smallest_eigenvectors_match_lapack():
    """Random covariances, flat (plane-like) ones, a repeated smallest eigenvalue, an isotropic
    and an all-zero matrix: the closed form agrees with eigh up to sign wherever the
    eigenvector is unique, and returns a unit eigenvector of the smallest eigenvalue everywhere."""
    from policy.model.octree_input import smallest_eigenvectors

    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(500, 3, 3)))
    lam = np.sort(rng.uniform(0, 1, (500, 3)), 1) * rng.uniform(1e-8, 1.0, (500, 1))
    lam[:100, 0] = 1e-6 * lam[:100, 1]  # flat neighbourhoods (the usual case)
    lam[100:110, 1] = lam[100:110, 0]  # repeated smallest eigenvalue: any vector of a plane
    cov = np.einsum("pij,pj,pkj->pik", q, lam, q)
    cov = np.concatenate([cov, [np.eye(3) * 2e-5, np.zeros((3, 3))]])
    v = smallest_eigenvectors(cov)
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0)
    ref = np.linalg.eigh(cov)[1][..., 0]
    unique = np.r_[np.ones(100, bool), np.zeros(10, bool), np.ones(390, bool), False, False]
    assert np.all(np.abs(np.einsum("pi,pi->p", v, ref))[unique] > 1 - 1e-6)
    smallest = np.linalg.eigvalsh(cov)[:, 0]
    residual = np.einsum("pij,pj->pi", cov, v) - smallest[:, None] * v
    assert np.all(np.linalg.norm(residual, axis=1) <= 1e-6 * np.abs(cov).max(axis=(1, 2)) + 1e-15)


def test_output_shapes(batch, cfg):
    torch.manual_seed(0)
    net = ZeroGraspNet(cfg).train()
    out = net(batch)
    gt, o = batch.octree_gt, batch.num_objects
    for d in range(cfg.latent_depth, cfg.depth + 1):
        assert out["logits"][d].shape == (gt.nnum[d],)
    n = gt.nnum[cfg.depth]
    for k, c in (("sdf", None), ("graspness", None), ("quality", None), ("depth", None), ("width", None),
                 ("normal", 3), ("approach", 3), ("closing", 3)):
        assert out[k].shape == ((n,) if c is None else (n, c)), k
    assert out["z"].shape == (o, cfg.z_dim) and out["kl"].shape == (o,)
    b = cfg.occlusion_blocks
    assert out["occlusion_fields"].shape == (o * 8 ** cfg.latent_depth, 2, b, b, b)
    assert out["occlusion_fields"].sum() > 0
    loss, terms = zerograsp_loss(out, batch, cfg)
    assert torch.isfinite(loss) and set(terms) >= {"occ", "normal", "sdf", "graspness", "quality", "angle", "width", "depth", "kl", "total"}


def test_gradients_reach_every_parameter(batch, cfg):
    cfg = dataclasses.replace(cfg, kl_free_nats=0.0)  # free bits stop the KL gradient while KL < the floor
    torch.manual_seed(0)
    net = ZeroGraspNet(cfg).train()
    loss, _ = zerograsp_loss(net(batch), batch, cfg)
    loss.backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing
    for part in ("occlusion", "multi_object", "cvae", "image", "encoder", "decoder"):
        assert any(n.startswith(part) for n, _ in net.named_parameters())


@pytest.mark.parametrize("off", ["use_cvae", "use_multi_object", "use_occlusion", "use_image", "all"])
def test_parts_switch_off(batch, cfg, off):
    flags = ("use_cvae", "use_multi_object", "use_occlusion", "use_image") if off == "all" else (off,)
    small = dataclasses.replace(cfg, **{f: False for f in flags})
    torch.manual_seed(0)
    net = ZeroGraspNet(small)
    assert net.num_parameters() < ZeroGraspNet(cfg).num_parameters()
    part = {"use_cvae": "cvae", "use_multi_object": "multi_object", "use_occlusion": "occlusion", "use_image": "image"}
    for f in flags:
        assert not hasattr(net, part[f])
    out = net(batch)
    loss, terms = zerograsp_loss(out, batch, small)
    assert torch.isfinite(loss) and ("kl" in terms) == small.use_cvae
    loss.backward()
    assert all(p.grad is not None for p in net.parameters())


@pytest.mark.parametrize("name", ["zerograsp", "zerograsp-large", "zerograsp-no-cvae", "zerograsp-no-multi-object",
                                  "zerograsp-no-occlusion"])
def test_shipped_weights_are_the_presets_they_are_named_after(name):
    """The policy's default file holds the ``zerograsp`` preset (latent level 2), and each other
    file (``zerograsp_large.safetensors``, the ablations' ``zerograsp_no_cvae.safetensors`` ...)
    the preset of its name: a preset edited without retraining, or a file swapped without the
    preset, fails here."""
    from policy.weights import DEFAULT_WEIGHTS, load_model

    path = DEFAULT_WEIGHTS.with_name(name.replace("-", "_") + ".safetensors")
    assert load_model(path).config == get_config(name), name
    assert get_config("zerograsp").latent_depth == get_config("zerograsp-large").latent_depth - 1


def test_octree_unet_preset_is_the_baseline(scenes):
    base, full = get_config("octree-unet"), get_config("zerograsp")
    assert not (base.use_cvae or base.use_multi_object or base.use_occlusion)
    net = ZeroGraspNet(base)
    assert net.num_parameters() < ZeroGraspNet(full).num_parameters() < 3_500_000
    batch = build_batch(scenes[1:], base)  # the full-size levels (5 mm voxels) run too
    loss, terms = zerograsp_loss(net(batch), batch, base)
    assert torch.isfinite(loss) and "kl" not in terms and f"occ_{base.depth}" in terms


def test_training_lowers_loss(trained):
    _, losses = trained
    assert np.isfinite(losses).all()
    assert np.mean(losses[-3:]) < 0.7 * np.mean(losses[:3])


def test_inference_returns_camera_frame_points_near_the_input(trained, scenes, cfg):
    net, _ = trained
    res = net.predict(scenes)
    assert [len(r) for r in res] == [len(s["objects"]) for s in scenes]
    for s, objs in zip(scenes, res):
        for obj, r in zip(s["objects"], objs):
            assert r["object_id"] == obj["object_id"] and r["label"] == obj["label"]
            m = len(r["points_m"])
            assert m > 10
            for k, shape in (("points_m", (m, 3)), ("normals", (m, 3)), ("approach", (m, 3)), ("closing", (m, 3)),
                             ("score", (m,)), ("width_m", (m,)), ("depth_m", (m,))):
                assert r[k].shape == shape and r[k].dtype == np.float32, k
            assert r["width_m"].max() <= cfg.width_scale_m and r["depth_m"].max() <= cfg.depth_scale_m
            assert np.allclose((r["approach"] * r["closing"]).sum(1), 0, atol=1e-5)
            # camera frame: the observed points have a reconstructed point nearby, and vice versa
            d_in, _ = cKDTree(r["points_m"]).query(obj["partial_points"])
            d_out, _ = cKDTree(obj["surface_points"]).query(r["points_m"])
            assert np.median(d_in) < 2 * cfg.voxel_size_m() and np.median(d_out) < 2 * cfg.voxel_size_m()
    assert net.training is False


def test_inference_without_targets_keeps_the_training_mode(scenes, cfg):
    net = ZeroGraspNet(cfg).train()
    batch = build_batch(scenes, cfg, with_targets=False)
    assert batch.octree_gt is None and batch.targets is None
    net.predict(batch)
    assert net.training
    with pytest.raises(ZeroGraspError, match="targets"):
        net(batch, grow=False)
    with pytest.raises(ZeroGraspError, match="prior_mean"):
        net(build_batch(scenes, cfg), z_source="mode")


def test_cvae_samples_differ_and_prior_mean_is_deterministic(trained, scenes):
    net, _ = trained
    a, b = net.predict(scenes), net.predict(scenes)
    for ra, rb in zip(a[0] + a[1], b[0] + b[1]):
        for k in ("points_m", "score", "approach"):
            np.testing.assert_array_equal(ra[k], rb[k])
    gen = torch.Generator().manual_seed(0)
    samples = net.predict_samples(scenes, 2, generator=gen)
    s0, s1 = [np.concatenate([r["score"] for r in s[0] + s[1]]) for s in samples]
    assert s0.shape != s1.shape or not np.array_equal(s0, s1)
    # encoded once: the prior-mean output equals predict(), the samples equal re-encoded ones
    mean_first = net.predict_samples(scenes, 2, generator=torch.Generator().manual_seed(0), with_mean=True)
    assert len(mean_first) == 3
    for ra, rb in zip(mean_first[0][0] + mean_first[0][1], a[0] + a[1]):
        np.testing.assert_allclose(ra["points_m"], rb["points_m"], atol=1e-5)
    for ra, rb in zip(mean_first[1][0] + mean_first[1][1], samples[0][0] + samples[0][1]):
        np.testing.assert_allclose(ra["score"], rb["score"], atol=1e-5)


def test_kl_divergence():
    def kl(*args):  # summed over the z dimensions
        return kl_divergence(*args).sum(1)

    mu, lv = torch.randn(3, 4), torch.randn(3, 4)
    assert kl_divergence(mu, lv, mu, lv).shape == (3, 4)  # per dimension
    assert torch.allclose(kl(mu, lv, mu, lv), torch.zeros(3), atol=1e-6)
    # Closed forms: a unit shift of the mean costs 0.5 per dimension; a variance s^2 against 1
    # costs 0.5 (s^2 - 1 - ln s^2); KL is not symmetric.
    zeros = torch.zeros(3, 4)
    assert torch.allclose(kl(zeros + 1.0, zeros, zeros, zeros), torch.full((3,), 2.0), atol=1e-6)
    lv2 = torch.full((3, 4), float(np.log(4.0)))
    assert torch.allclose(kl(zeros, lv2, zeros, zeros), torch.full((3,), 4 * 0.5 * (4.0 - 1.0 - np.log(4.0))), atol=1e-5)
    assert not torch.allclose(kl(zeros, lv2, zeros, zeros), kl(zeros, zeros, zeros, lv2))


def test_multi_object_attention_stays_within_a_scene_and_is_translation_invariant():
    torch.manual_seed(0)
    enc = MultiObjectEncoder(24, 2, 2, 2, 0.04, 1.28).eval()
    x, pos = torch.randn(10, 24), torch.rand(10, 3)
    scene = torch.tensor([0] * 6 + [1] * 4)
    y = enc(x, pos, scene)
    x2, pos2 = x.clone(), pos.clone()
    x2[6:] = torch.randn(4, 24)
    pos2[6:] += 0.3
    y2 = enc(x2, pos2, scene)
    assert torch.allclose(y[:6], y2[:6], atol=1e-6) and not torch.allclose(y[6:], y2[6:])
    assert torch.allclose(enc(x, pos + torch.tensor([0.2, -0.1, 0.5]), scene), y, atol=1e-4)  # RoPE: relative only
    assert not torch.allclose(enc(x, pos * 2, scene), y, atol=1e-3)
    with pytest.raises(ValueError, match="ordered by scene"):
        enc(x, pos, scene.flip(0))


def test_the_network_imports_after_the_env_has_rendered():
    """ocnn's Triton bundles an LLVM that clashes with Mesa's llvmpipe (policy/__init__.py): in a
    fresh process, render first (EGL, and OSMesa whose import alone loads llvmpipe), then import
    the network and run it. Both processes run at the same time."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import sys, gymnasium as gym, zerograsp_env, torch\n"
        "env = gym.make('ZeroGraspPick-v0', num_objects=1, width=64, height=48)\n"
        "obs, _ = env.reset(seed=0)\n"
        "assert obs['rgb'].any() and 'triton' not in sys.modules\n"
        "from policy.model import ZeroGraspNet, get_config\n"
        "assert 'triton' in sys.modules\n"
        "print(sum(p.numel() for p in ZeroGraspNet(get_config('tiny')).parameters()))\n"
        "env.close()\n"
    )
    root = Path(__file__).resolve().parents[1]
    procs = {
        gl: subprocess.Popen([sys.executable, "-c", code], cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env={**os.environ, "MUJOCO_GL": gl, "PYOPENGL_PLATFORM": gl})
        for gl in ("egl", "osmesa")
    }
    for gl, proc in procs.items():
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, (gl, proc.returncode, err[-2000:])  # -11: the segfault
        assert int(out.split()[-1]) > 0, gl


# ------------------------------------------------------------------ binned heads, new losses
def test_inplane_angle_round_trip_and_finger_swap():
    """closing_from_angle inverts inplane_angle; a closing direction and its negation (the same
    parallel-jaw grasp) have the same angle in [0, pi); the closing stays orthogonal to the approach."""
    from policy.model.grasp_bins import closing_from_angle, inplane_angle

    g = torch.Generator().manual_seed(0)
    x = torch.nn.functional.normalize(torch.randn(500, 3, generator=g, dtype=torch.float64), dim=1)
    x[0] = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)  # along the reference axis: the fallback
    y = torch.nn.functional.normalize(torch.cross(x, torch.randn(500, 3, generator=g, dtype=torch.float64), dim=1), dim=1)
    a = inplane_angle(x, y)
    assert (a >= 0).all() and (a < np.pi).all()
    torch.testing.assert_close(inplane_angle(x, -y), a, atol=1e-9, rtol=0)
    back = closing_from_angle(x, a)
    assert ((back * y).sum(1).abs() > 1 - 1e-9).all()  # the same line (sign-free)
    assert (back * x).sum(1).abs().max() < 1e-9
    assert len(set(np.round(a.numpy(), 3))) > 400  # angles spread, not a constant


def test_binned_values():
    from policy.model.grasp_bins import bin_centers, expected_value, value_to_bin

    assert value_to_bin(torch.tensor([0.0, 0.09, 0.1, 0.55, 1.0, 1.7, -0.2]), 10).tolist() == [0, 0, 1, 5, 9, 9, 0]
    sharp = torch.full((3, 10), -30.0)
    sharp[torch.arange(3), torch.tensor([0, 4, 9])] = 30.0
    torch.testing.assert_close(expected_value(sharp), bin_centers(10)[[0, 4, 9]])
    assert expected_value(torch.zeros(1, 10)).item() == pytest.approx(0.5)


def test_graspness_loss_ignores_unknown_voxels_and_does_not_collapse(batch, cfg):
    """Voxels without evidence (grasp_evidence = 0) do not enter the graspness term; on known
    voxels the gradient pushes a zero prediction up where the executed graspness is positive
    (an L1 loss on sparse targets pulls everything to the median 0)."""
    torch.manual_seed(0)
    net = ZeroGraspNet(cfg)
    pred = {k: v.detach() if torch.is_tensor(v) else v for k, v in net(batch).items()}
    tg = batch.targets
    idx = batch.octree_gt.nempty_index(cfg.depth)
    known = tg["grasp_evidence"] > 0
    unknown_nodes = idx[~known]
    batch2 = dataclasses.replace(batch, targets={**tg, "grasp_evidence": torch.where(
        torch.arange(len(known)) % 2 == 0, tg["grasp_evidence"], torch.zeros_like(tg["grasp_evidence"]))})
    half_unknown = idx[batch2.targets["grasp_evidence"] == 0]
    logit = torch.zeros_like(pred["graspness_logit"], requires_grad=True)
    p2 = {**pred, "graspness_logit": logit}
    _, terms = zerograsp_loss(p2, batch2, cfg)
    terms["graspness"].backward()
    assert torch.all(logit.grad[half_unknown] == 0) and len(half_unknown) > len(unknown_nodes)
    pos = idx[(batch2.targets["grasp_evidence"] > 0) & (tg["graspness"] > 0.5)]
    assert len(pos) > 0 and torch.all(logit.grad[pos] < 0)  # descent raises them


def test_posterior_sees_the_grasp_targets(batch, cfg):
    """E(z | x, y) changes when only the grasp targets change (same shapes), the prior does not."""
    torch.manual_seed(0)
    net = ZeroGraspNet(cfg).eval()
    with torch.no_grad():
        enc = net.encode(batch)
        x = enc["latent"]
        tg = batch.targets
        other = {**tg, "graspness": 1.0 - tg["graspness"], "grasp_mask": ~tg["grasp_mask"]}
        mu1, _ = net.cvae.posterior_dist(x, batch.octree_in, cfg.latent_depth, batch.octree_gt, tg)
        mu2, _ = net.cvae.posterior_dist(x, batch.octree_in, cfg.latent_depth, batch.octree_gt, other)
    assert (mu1 - mu2).abs().max() > 1e-6  # exactly 0 when the posterior ignores the grasps


def test_prior_spread_separates_occluded_and_visible_parts():
    """The training log's CVAE check: two prior samples that differ only away from the observed
    points give a spread on the occluded part and none on the visible part."""
    from policy.train import prior_spread_mm

    seen = np.stack([np.linspace(0, 0.05, 50), np.zeros(50), np.zeros(50)], 1)
    hidden = seen + [0.0, 0.0, 0.05]

    class TwoShapes:
        config = get_config("tiny")

        def predict_samples(self, items, n, generator=None):
            a = np.concatenate([seen, hidden])
            b = np.concatenate([seen, hidden + [0.0, 0.004, 0.0]])  # occluded part moved 4 mm
            return [[[{"points_m": a}]], [[{"points_m": b}]]]

    occ, vis = prior_spread_mm(TwoShapes(), {"objects": [{"partial_points": seen}]}, torch.Generator())
    assert occ == pytest.approx(4.0, abs=0.01) and vis == pytest.approx(0.0, abs=1e-9)


def test_free_bits_leave_a_small_kl_unpenalised(batch, cfg):
    """A z dimension whose KL is below kl_free_nats gets no gradient from the KL term; one above
    it does (free bits against posterior collapse)."""
    pred = {"kl": torch.zeros(batch.num_objects)}
    kl = torch.zeros(batch.num_objects, cfg.z_dim)
    kl[:, 0] = 3 * cfg.kl_free_nats  # above the floor
    kl[:, 1] = 0.5 * cfg.kl_free_nats  # below it
    kl.requires_grad_(True)
    torch.manual_seed(0)
    with torch.no_grad():
        out = ZeroGraspNet(cfg)(batch)
    out = {**out, "kl_per_dim": kl, "kl": kl.sum(1)}
    total, terms = zerograsp_loss(out, batch, cfg)
    (total - total.detach()).backward()
    assert kl.grad[:, 0].abs().min() > 0 and torch.all(kl.grad[:, 1] == 0)
    assert float(terms["kl_objective"]) == pytest.approx(3 * cfg.kl_free_nats + (cfg.z_dim - 1) * cfg.kl_free_nats, rel=1e-5)


def test_image_features_sample_the_pixel_under_each_point():
    """A feature map holding each cell's own pixel-centre coordinates (full-resolution pixels)
    gives back the projection of the point: the unprojection follows the OpenCV pixel
    convention at any stride; points behind the camera or outside the image get zeros."""
    from policy.model.image_encoder import sample_image_features

    h, w, stride = 48, 64, 8
    K = torch.tensor([[50.0, 0.0, 31.5], [0.0, 50.0, 23.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
    rows, cols = torch.meshgrid(torch.arange(h // stride), torch.arange(w // stride), indexing="ij")
    fmap = torch.stack([cols * stride + (stride - 1) / 2, rows * stride + (stride - 1) / 2]).float()  # (2, 6, 8)
    uv = torch.tensor([[20.3, 17.6], [31.5, 23.5], [40.0, 30.25]], dtype=torch.float64)
    z = torch.tensor([0.5, 0.7, 1.1], dtype=torch.float64)
    pts = torch.stack([(uv[:, 0] - K[0, 2]) * z / K[0, 0], (uv[:, 1] - K[1, 2]) * z / K[1, 1], z], 1)
    out = sample_image_features(fmap, pts, K, (h, w))
    assert torch.allclose(out.double(), uv, atol=1e-3)
    away = torch.tensor([[0.0, 0.0, -0.5], [5.0, 0.0, 0.5]], dtype=torch.float64)  # behind; far right
    assert torch.all(sample_image_features(fmap, away, K, (h, w)) == 0)


def test_image_features_follow_the_rgb_of_each_objects_pixels(scenes, cfg):
    """Recolouring one object's pixels changes the image features of that object's input
    voxels; the features are zero on empty nodes; a scene without rgb is refused."""
    torch.manual_seed(0)
    net = ZeroGraspNet(cfg).eval()
    scene = scenes[0]
    base = build_batch([scene], cfg, with_targets=False)
    recoloured = dict(scene, rgb=np.where((scene["segmentation"] == 1)[..., None], 255, scene["rgb"]).astype(np.uint8))
    other = build_batch([recoloured], cfg, with_targets=False)
    with torch.no_grad():
        f0, f1 = net.image_features(base), net.image_features(other)
    octree, d = base.octree_in, cfg.depth
    nempty = octree.nempty_mask(d)
    obj = octree.batch_id(d)
    assert torch.all(f0[~nempty] == 0) and f0[nempty].abs().sum() > 0
    changed = (f0 - f1).abs().sum(1) > 1e-6
    assert changed[nempty & (obj == 0)].float().mean() > 0.5  # object label 1 is object 0
    assert not changed[nempty & (obj == 2)].any()  # the far object's pixels lie outside the receptive field
    with pytest.raises(ZeroGraspError, match="rgb"):
        build_batch([{k: v for k, v in scene.items() if k != "rgb"}], cfg, with_targets=False)
