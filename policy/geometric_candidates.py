"""Candidate stage of the ``geometric`` policy: sampling gripper frames on an object's observed
points and measuring each frame in its finger slab (vectorised over all frames).

Gripper frame = GraspNet: x approach, y closing, z = x × y, origin at the TCP (centre between
the finger pads); everything else in the world frame [m]. See :mod:`policy.geometric` for the
algorithm (steps 2-4 live here).
"""

from __future__ import annotations

import numpy as np

from zerograsp_env.hand import HandGeometry

from .geometric_config import GeometricConfig
from .perception import DepthView, free_space_state

__all__ = ["box_corner_offsets", "gripper_frames", "measure_frames", "perp_basis", "sample_frames", "tilted_approaches"]

_HAND = HandGeometry()
_DOWN = np.array([0.0, 0.0, -1.0])


# ------------------------------------------------------------------------------- frames
def perp_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (F, 3) spanning the plane perpendicular to each approach a (F, 3)."""
    ref = np.where(np.abs(a[:, 1:2]) < 0.9, np.array([[0.0, 1.0, 0.0]]), np.array([[1.0, 0.0, 0.0]]))
    e1 = ref - np.sum(ref * a, axis=1, keepdims=True) * a
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(a, e1)
    return e1, e2


def gripper_frames(approach: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Gripper rotations (F, 3, 3), columns [approach, closing, approach x closing], from unit
    approaches (F, 3) and in-plane angles (F,) [rad] of the closing direction in :func:`perp_basis`."""
    e1, e2 = perp_basis(approach)
    y = np.cos(angles)[:, None] * e1 + np.sin(angles)[:, None] * e2
    z = np.cross(approach, y)
    return np.stack([approach, y, z], axis=2)


def box_corner_offsets(R: np.ndarray, opening_m: float) -> np.ndarray:
    """(F,) lowest world-z offset [m] of any hand box corner from the TCP, for gripper frames
    R (F, 3, 3) opened to ``opening_m`` [m]."""
    boxes = _HAND.boxes(opening_m)  # (B, 2, 3) [min, max] corners in the gripper frame
    idx = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    corners = np.concatenate([np.stack([b[idx[:, 0], 0], b[idx[:, 1], 1], b[idx[:, 2], 2]], axis=1) for b in boxes])
    return np.min(np.einsum("fj,cj->fc", R[:, 2, :], corners), axis=1)


def tilted_approaches(cam_pos: np.ndarray, cfg: GeometricConfig) -> np.ndarray:
    """(A, 3) tilted unit approach directions (top-down excluded): ``cfg.tilt_angles_deg`` from
    vertical x ``cfg.num_tilt_azimuths`` azimuths, the first pointing at the camera's azimuth."""
    dirs = []
    cam_h = cam_pos[:2] / max(np.linalg.norm(cam_pos[:2]), 1e-9)
    base_az = np.arctan2(cam_h[1], cam_h[0])
    for tilt in np.radians(cfg.tilt_angles_deg):
        for k in range(cfg.num_tilt_azimuths):
            az = base_az + 2 * np.pi * k / cfg.num_tilt_azimuths
            dirs.append([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
    return np.array(dirs).reshape(-1, 3)


def sample_frames(
    nrm: np.ndarray, cam_pos: np.ndarray, cfg: GeometricConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Seed points and gripper frames of one object (step 2 of :mod:`policy.geometric`).

    ``cfg.num_samples_per_object`` seeds; per seed the approaches top-down, along the negated
    seed normal (when within ``cfg.max_normal_tilt_deg`` of vertical, else a random tilted
    one) and a random tilted one, each with ``cfg.num_inplane_angles`` closing directions
    over 180 deg (randomly offset).

    Args:
        nrm: (M, 3) unit normals of the object's points (NaN = unknown).
        cam_pos: (3,) camera centre [m].
        cfg: The policy's parameters.
        rng: Sampling generator (draws in order: seeds, tilted picks, in-plane offsets).

    Returns:
        ``(seed_index (F,), R (F, 3, 3))``: per frame the index of its seed point, and the frame.
    """
    M = len(nrm)
    S = cfg.num_samples_per_object
    seeds = rng.choice(M, S, replace=M < S)
    tilted = tilted_approaches(cam_pos, cfg)
    # Approaches per seed: top-down, negated normal (if near vertical, else a tilted one), tilted.
    a_list = [np.tile(_DOWN, (S, 1))]
    n_seed = nrm[seeds]
    a_norm = -n_seed
    cos_max = np.cos(np.radians(cfg.max_normal_tilt_deg))
    ok_norm = np.all(np.isfinite(a_norm), axis=1) & (-a_norm[:, 2] >= cos_max)
    ok_norm &= -a_norm[:, 2] < np.cos(np.radians(8.0))  # not a duplicate of top-down
    pick = rng.integers(0, len(tilted), size=(S, 2))
    a_list.append(np.where(ok_norm[:, None], np.nan_to_num(a_norm), tilted[pick[:, 0]]))
    a_list.append(tilted[pick[:, 1]])
    A = len(a_list)
    Kang = cfg.num_inplane_angles
    approach = np.stack(a_list, axis=1)  # (S, A, 3)
    approach /= np.linalg.norm(approach, axis=2, keepdims=True)
    offsets = rng.uniform(0, np.pi / Kang, size=(S, A, 1))
    angles = offsets + np.arange(Kang)[None, None, :] * (np.pi / Kang)  # (S, A, K)
    a_f = np.repeat(approach.reshape(-1, 3), Kang, axis=0)
    R = gripper_frames(a_f, angles.reshape(-1))  # (F, 3, 3)
    return np.repeat(seeds, A * Kang), R


def measure_frames(
    pts: np.ndarray, nrm: np.ndarray, seed_pos: np.ndarray, R: np.ndarray, view: DepthView, cfg: GeometricConfig
) -> dict | None:
    """Width, depth, centring and contact quality of every (frame, depth offset) (steps 3-4).

    Args:
        pts: (M, 3) the object's voxel-downsampled points [m].
        nrm: (M, 3) their unit normals (NaN = unknown).
        seed_pos: (F, 3) seed point of each frame [m].
        R: (F, 3, 3) gripper frames.
        view: The depth observation (for the hidden-side test).
        cfg: The policy's parameters.

    Returns:
        Arrays of leading size C (per chunk of frames, the frames for each depth offset of
        ``cfg.depth_offsets_m`` in turn): ``pos`` (C, 3) TCP [m], ``R`` (C, 3, 3), ``width``
        commanded width [m], ``tcp_depth`` / ``ideal_depth`` actual / ideal TCP depth below the
        part's top [m], ``q_lo`` / ``q_hi`` mean outward normal component at each contact,
        ``s_lo`` / ``s_hi`` silhouette-slope cosines, ``n_lo`` / ``n_hi`` contact point counts,
        ``hid_lo`` / ``hid_hi`` hidden closing sides, ``width_obj`` object extent [m] and
        ``status`` ("ok", "too_wide" or "empty"); None without frames.
    """
    ph = _HAND.pad_half_length_m
    hf = _HAND.finger_height_m / 2
    bw, g = cfg.gap_bin_m, cfg.gap_bins
    nb = int(np.ceil((cfg.max_object_width_m + 0.02) / bw))
    B = 2 * nb + 1
    depths = np.asarray(cfg.depth_offsets_m, dtype=np.float64)
    Dn = len(depths)
    F = len(R)
    normal_ok = np.all(np.isfinite(nrm), axis=1)
    nrm32 = np.where(normal_ok[:, None], nrm, 0.0).astype(np.float32)
    pts32 = pts.astype(np.float32)
    px, py, pz = pts32[:, 0], pts32[:, 1], pts32[:, 2]
    nx, nyy, nz = nrm32[:, 0], nrm32[:, 1], nrm32[:, 2]
    # Table limit on the TCP position along the approach (conservative: widest opening).
    o = box_corner_offsets(R, cfg.max_width_m)
    a_z = R[:, 2, 0]
    lim_z = np.maximum(cfg.table_clearance_m - o, cfg.min_tcp_height_m)

    keys = ("pos", "R", "width", "tcp_depth", "ideal_depth", "q_lo", "q_hi", "n_lo", "n_hi",
            "s_lo", "s_hi", "hid_lo", "hid_hi", "width_obj", "status")
    res = {k: [] for k in keys}
    chunk = max(1, 1500000 // max(len(pts), 1))
    big = np.float32(1e3)
    hw = hf + cfg.silhouette_band_m
    sil_in = hf - 0.004  # silhouette bands: |z| in [hf - 4 mm, hf + band]
    sil_dz = sil_in + hw  # distance between the two band centres
    levels = np.array([-ph, 0.0, ph])
    for s in range(0, F, chunk):
        e = min(F, s + chunk)
        Rc, sp = R[s:e], seed_pos[s:e]
        f = e - s
        # Seed-centred gripper-frame coordinates R^T (p - s), by broadcasting (no BLAS:
        # tiny matrices, and BLAS threads thrash on a shared 2-core machine).
        Y, Z = Rc[:, :, 1].astype(np.float32), Rc[:, :, 2].astype(np.float32)
        sy = np.sum(sp * Rc[:, :, 1], axis=1).astype(np.float32)
        sz = np.sum(sp * Rc[:, :, 2], axis=1).astype(np.float32)
        zf = px[None] * Z[:, 0:1] + py[None] * Z[:, 1:2] + pz[None] * Z[:, 2:3] - sz[:, None]
        yf = px[None] * Y[:, 0:1] + py[None] * Y[:, 1:2] + pz[None] * Y[:, 2:3] - sy[:, None]
        # Wide slab: the finger slab |z| <= hf plus silhouette bands on both sides of it.
        slab = (np.abs(zf) <= hw) & (np.abs(yf) <= nb * bw)
        # From here on: flat (ragged) arrays over the slab entries, grouped by frame. Every
        # frame holds at least its seed (y = z = 0), so no group is empty.
        fi, mi = np.nonzero(slab)
        starts = np.searchsorted(fi, np.arange(f))
        ye = yf[fi, mi]
        ze = zf[fi, mi]
        ins = np.abs(ze) <= hf  # inside the finger slab
        band_a, band_b = ze <= -sil_in, ze >= sil_in
        A = Rc[:, :, 0].astype(np.float32)
        sx = np.sum(sp * Rc[:, :, 0], axis=1).astype(np.float32)
        xe = (px[None] * A[:, 0:1] + py[None] * A[:, 1:2] + pz[None] * A[:, 2:3] - sx[:, None])[fi, mi]
        nye = (nx[None] * Y[:, 0:1] + nyy[None] * Y[:, 1:2] + nz[None] * Y[:, 2:3])[fi, mi]
        noke = normal_ok[mi]
        be = np.clip(np.round(ye / bw).astype(np.int64) + nb, 0, B - 1)
        occ = np.zeros((f, B), dtype=bool)
        occ[fi[ins], be[ins]] = True
        occ[:, nb] = True  # the seed's own bin
        emp = np.concatenate([~occ, np.ones((f, g), dtype=bool)], axis=1).astype(np.int32)
        cs = np.concatenate([np.zeros((f, 1), np.int32), np.cumsum(emp, axis=1)], axis=1)
        run = (cs[:, g:g + B] - cs[:, :B]) == g  # run[j]: bins j..j+g-1 all empty
        r_idx = nb + np.argmax(run[:, nb:], axis=1)
        emp_l = np.concatenate([np.ones((f, g), dtype=bool), ~occ], axis=1).astype(np.int32)
        csl = np.concatenate([np.zeros((f, 1), np.int32), np.cumsum(emp_l, axis=1)], axis=1)
        run_l = (csl[:, g + 1:g + 1 + B] - csl[:, 1:1 + B]) == g  # bins j-g+1..j all empty
        l_idx = nb - np.argmax(run_l[:, nb::-1], axis=1)
        inseg_w = (be > l_idx[fi]) & (be < r_idx[fi])
        inseg = inseg_w & ins
        x_top = np.minimum.reduceat(np.where(inseg, xe, big), starts)
        has = x_top < big
        # The part's observed extent along the approach, down to its first gap (a U block's
        # prong seen from its tip: the pads must not slide past it into the gap).
        bx = np.floor((xe - np.where(has, x_top, 0)[fi]) / bw).astype(np.int64)
        Bx = int(np.ceil((depths[-1] + ph) / bw)) + g + 1
        occ_x = np.zeros((f, Bx), dtype=bool)
        okx = inseg & (bx >= 0) & (bx < Bx)
        occ_x[fi[okx], bx[okx]] = True
        emp_x = np.concatenate([~occ_x, np.ones((f, g), dtype=bool)], axis=1).astype(np.int32)
        csx = np.concatenate([np.zeros((f, 1), np.int32), np.cumsum(emp_x, axis=1)], axis=1)
        gap_at = np.argmax((csx[:, g:g + Bx] - csx[:, :Bx]) == g, axis=1)  # first empty run
        before_gap = inseg & (bx < gap_at[fi])
        x_bot = np.maximum.reduceat(np.where(before_gap, xe, -big), starts)
        x_bot = np.where(x_bot > -big / 2, x_bot, x_top)
        # Only a top face seen in the slab (the side faces are edge-on or hidden): the
        # part is taken to go down to the table (at most 5 cm).
        with np.errstate(divide="ignore", invalid="ignore"):
            to_table = np.where(a_z[s:e] < -1e-6, (sp[:, 2] + a_z[s:e] * x_top) / -a_z[s:e], 0.0)
        flat = (x_bot - x_top) < 0.008
        x_bot = np.where(flat, x_top + np.clip(to_table, x_bot - x_top, 0.05), x_bot)
        # Ideal TCP depth: halfway down the part's observed extent along the approach.
        ideal = np.clip(0.5 * (x_bot - x_top), cfg.ideal_depth_range_m[0], cfg.ideal_depth_range_m[1])
        # TCP z = seed z + a_z * tcp_x (+ closing z * centre, ignored: table re-checked later)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_max = np.where(a_z[s:e] < -1e-6, (lim_z[s:e] - sp[:, 2]) / a_z[s:e], np.inf)
        # Silhouette slope of each closing extreme across the finger slab: the contact
        # normal's tilt about the approach, seen even where the side face is not (measured
        # once down to the deepest pads, not per depth).
        fr_w = inseg_w & (xe <= (np.minimum(x_top + depths[-1], x_max) + ph).astype(np.float32)[fi])
        q_sil = []
        for red, fill in ((np.minimum, big), (np.maximum, -big)):
            ya = red.reduceat(np.where(fr_w & band_a, ye, fill), starts)
            yb = red.reduceat(np.where(fr_w & band_b, ye, fill), starts)
            okab = (np.abs(ya) < big / 2) & (np.abs(yb) < big / 2)
            slope = (yb - ya) / sil_dz
            q_sil.append(np.where(okab, 1.0 / np.sqrt(1.0 + slope**2), np.nan))
        band = cfg.contact_band_m
        for k in range(Dn):
            tcp_x = np.minimum(x_top + depths[k], x_max)
            # The pads must overlap the part's observed extent: min_pad_overlap_m of it, or
            # most of it when it is shorter (at least 4 mm: its hidden part goes deeper).
            extent = np.maximum(x_bot - x_top, 0.004)
            overlap = np.minimum(tcp_x + ph, x_top + extent) - np.maximum(tcp_x - ph, x_top)
            reach = overlap >= np.minimum(cfg.min_pad_overlap_m, 0.8 * extent) - 1e-9
            tx = tcp_x.astype(np.float32)[fi]
            fr = inseg & (xe <= tx + ph)
            nfr = np.add.reduceat(fr.astype(np.int32), starts)
            y_lo = np.minimum.reduceat(np.where(fr, ye, big), starts)
            y_hi = np.maximum.reduceat(np.where(fr, ye, -big), starts)
            pad = fr & (xe >= tx - ph) & noke
            c_hi = pad & (ye >= y_hi[fi] - band)
            c_lo = pad & (ye <= y_lo[fi] + band)
            n_hi = np.add.reduceat(c_hi.astype(np.int32), starts)
            n_lo = np.add.reduceat(c_lo.astype(np.int32), starts)
            # Mean normal component along the outward closing direction at each contact.
            q_hi = np.add.reduceat(np.where(c_hi, nye, 0), starts) / np.maximum(n_hi, 1)
            q_lo = np.add.reduceat(np.where(c_lo, -nye, 0), starts) / np.maximum(n_lo, 1)
            q_hi = np.where(n_hi > 0, q_hi, np.nan)
            q_lo = np.where(n_lo > 0, q_lo, np.nan)
            # Hidden closing sides: is the space just beyond each extreme seen as free?
            y_lo_s = np.where(nfr > 0, y_lo, 0.0)
            y_hi_s = np.where(nfr > 0, y_hi, 0.0)
            probe = np.zeros((f, 2, 3, 3))
            probe[:, :, :, 0] = tcp_x[:, None, None] + levels[None, None, :]
            probe[:, 0, :, 1] = (y_lo_s - 0.004)[:, None]
            probe[:, 1, :, 1] = (y_hi_s + 0.004)[:, None]
            pw = np.matmul(probe.reshape(f, 6, 3), np.transpose(Rc, (0, 2, 1))) + sp[:, None, :]
            st = free_space_state(view, pw, cfg.occlusion_tolerance_m, 0.05).reshape(f, 2, 3)
            hidden = np.any(st != 0, axis=2)  # (f, 2)
            hm = cfg.hidden_side_margin_m
            lo_ext = y_lo_s - hm * hidden[:, 0]
            hi_ext = y_hi_s + hm * hidden[:, 1]
            width_obj = hi_ext - lo_ext
            centre = 0.5 * (hi_ext + lo_ext)
            status = np.full(f, "ok", dtype=object)
            status[width_obj > cfg.max_object_width_m] = "too_wide"
            status[(~has) | (~reach) | (nfr < 3)] = "empty"
            width_cmd = np.minimum(width_obj + cfg.width_margin_m, cfg.max_width_m)
            local_tcp = np.stack([tcp_x, centre, np.zeros(f)], axis=1)
            pos = np.einsum("fij,fj->fi", Rc, local_tcp) + sp
            res["pos"].append(pos)
            res["R"].append(Rc)
            res["width"].append(width_cmd)
            res["tcp_depth"].append(tcp_x - x_top)
            res["ideal_depth"].append(ideal)
            res["q_lo"].append(q_lo)
            res["q_hi"].append(q_hi)
            res["s_lo"].append(q_sil[0])
            res["s_hi"].append(q_sil[1])
            res["n_lo"].append(n_lo)
            res["n_hi"].append(n_hi)
            res["hid_lo"].append(hidden[:, 0])
            res["hid_hi"].append(hidden[:, 1])
            res["width_obj"].append(width_obj)
            res["status"].append(status)
    if not res["pos"]:
        return None
    return {k: np.concatenate(v) for k, v in res.items()}
