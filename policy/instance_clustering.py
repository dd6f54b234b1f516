"""Clustering stage of the depth segmentation (steps 4-5 of :mod:`policy.instance_segmentation`)
on an image crop: the 8-neighbour connectivity graph of foreground pixels, concave-crease
splitting, colour cuts and merges, connected components, small-component removal, ordering
by size, and the filling of no-return pixels surrounded by one object.

Inputs are organised (h, w, 3) world points [m] and (h, w) masks of one crop; everything is
vectorised numpy / scipy (:mod:`scipy.ndimage` filters and shifts,
:func:`scipy.sparse.csgraph.connected_components`).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.csgraph import connected_components

from .segmentation_config import REFERENCE_PIXELS, DepthSegmentationConfig

__all__ = ["cluster_instances", "fill_dropouts"]


def fill_dropouts(labels: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Give a no-return pixel the label held by most of its valid 8-neighbours (if any).

    The label must outnumber the other labels together and, separately, the valid background
    neighbours, so dropouts along an object's silhouette are shared between it and the table.

    Args:
        labels: (h, w) int32 labels, 0 = background.
        valid: (h, w) bool, the pixels with a depth return.

    Returns:
        (h, w) int32 labels with the won holes filled.
    """
    K = int(labels.max())
    holes = ~valid
    if K == 0 or not holes.any():
        return labels
    ring = np.ones((3, 3), dtype=np.int16)
    ring[1, 1] = 0
    # votes[k]: valid 8-neighbours labelled k of each pixel (index 0: valid background)
    votes = np.stack([ndimage.correlate(((labels == k) & valid).astype(np.int16), ring, mode="constant")
                      for k in range(K + 1)])
    best = votes[1:].argmax(axis=0) + 1
    best_votes = np.take_along_axis(votes, best[None], axis=0)[0]
    wins = holes & (best_votes > votes[0]) & (2 * best_votes > votes[1:].sum(axis=0))
    out = labels.copy()
    out[wins] = best[wins]
    return out


def cluster_instances(
    pw: np.ndarray,
    z: np.ndarray,
    seed_fg: np.ndarray,
    fringe: np.ndarray,
    rgb: np.ndarray | None,
    K: np.ndarray,
    cam_pos: np.ndarray,
    radius: int,
    grow: int,
    full_shape: tuple[int, int],
    config: DepthSegmentationConfig,
) -> np.ndarray:
    """Steps 4-5 of :func:`policy.instance_segmentation.segment_instances` on a (h, w) crop.

    Args:
        pw: (h, w, 3) world points of the crop [m].
        z: (h, w) z-depth [m] (0 = no return).
        seed_fg: (h, w) bool seed foreground (clearly above the support plane).
        fringe: (h, w) bool fringe pixels (join an object they connect to, never start one).
        rgb: Optional (h, w, 3) colour crop.
        K: (3, 3) intrinsics [px].
        cam_pos: (3,) camera centre in the world [m].
        radius: Crease chord half length [px] (already scaled to the image).
        grow: Breadth-first steps crease and fringe pixels may join a component over.
        full_shape: (H, W) of the whole image (for the resolution-scaled parameters).
        config: Clustering parameters.

    Returns:
        (h, w) int32 labels, 1..K by decreasing pixel count, small components dropped.
    """
    H, W = seed_fg.shape
    H_full, W_full = full_shape
    fg = seed_fg | fringe
    labels = np.zeros((H, W), dtype=np.int32)
    # 4. connectivity graph on the image grid; optional concave-crease pixels split later
    focal = 0.5 * (abs(K[0, 0]) + abs(K[1, 1]))
    thr = np.maximum(config.connect_distance_m, config.connect_pixel_factor * z / focal)  # (H, W)
    chroma = dark = None
    if rgb is not None and (config.max_chroma_difference is not None or config.merge_chroma_difference is not None):
        c = np.asarray(rgb, dtype=np.float64)
        total = c.sum(axis=-1)
        chroma = c / np.maximum(total, 1e-9)[..., None]
        dark = total / 3.0 < config.chroma_min_intensity
    ea, eb = _grid_edges(
        pw, fg, thr, config.connectivity, None if config.max_chroma_difference is None else chroma, dark,
        config.max_chroma_difference,
    )
    crease = np.zeros((H, W), dtype=bool)
    if config.crease_ratio is not None:
        pts = pw
        smooth = round(config.crease_smooth_px * W_full / 640.0)
        if smooth > 0:  # box filter normalised over the seed pixels
            size = 2 * smooth + 1
            w = ndimage.uniform_filter(seed_fg.astype(np.float64), size=size, mode="constant")
            pts = np.stack(
                [ndimage.uniform_filter(np.where(seed_fg, pw[..., i], 0.0), size=size, mode="constant") for i in range(3)],
                axis=-1,
            ) / np.maximum(w, 1e-9)[..., None]
        crease = seed_fg & _concave_creases(pts, seed_fg, thr, cam_pos, radius, config.crease_ratio)
        if config.crease_min_neighbors > 0:  # isolated crease pixels are noise, lines are creases
            n_nb = ndimage.correlate(crease.astype(np.int16), np.ones((3, 3), np.int16), mode="constant") - crease
            crease &= n_nb >= config.crease_min_neighbors
        if config.crease_dilate_px > 0:  # close pinholes in crease lines
            crease = seed_fg & ndimage.binary_dilation(crease, iterations=config.crease_dilate_px)
    crease |= fringe
    flat_crease = crease.reshape(-1)
    seed_edge = ~flat_crease[ea] & ~flat_crease[eb]
    seeds = np.flatnonzero((fg & ~crease).reshape(-1))
    compact = np.full(H * W, -1, dtype=np.int64)
    compact[seeds] = np.arange(len(seeds))
    r, c = compact[ea[seed_edge]], compact[eb[seed_edge]]
    graph = sparse.coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(len(seeds), len(seeds)))
    _, comp = connected_components(graph, directed=False)
    flat = np.zeros(H * W, dtype=np.int64)  # component id + 1, 0 = none
    flat[seeds] = comp + 1
    if crease.any():  # crease pixels join the component they connect to (breadth-first)
        for _ in range(grow):
            grow_b = (flat[ea] > 0) & (flat[eb] == 0)
            grow_a = (flat[eb] > 0) & (flat[ea] == 0)
            if not (grow_a.any() or grow_b.any()):
                break
            flat[eb[grow_b]] = flat[ea[grow_b]]
            flat[ea[grow_a]] = flat[eb[grow_a]]

    if chroma is not None and config.merge_chroma_difference is not None:
        flat = _merge_similar_colours(flat, ea, eb, chroma.reshape(-1, 3), dark.reshape(-1), config)

    # 5. drop small components, order by decreasing size (ties: first pixel in row-major order)
    nodes = np.flatnonzero(flat)
    ids, first, sizes = np.unique(flat[nodes], return_index=True, return_counts=True)
    min_px = max(1, round(config.min_pixels * H_full * W_full / REFERENCE_PIXELS))
    kept = np.flatnonzero(sizes >= min_px)
    order = kept[np.lexsort((first[kept], -sizes[kept]))]
    new_label = np.zeros(int(ids.max()) + 1 if len(ids) else 1, dtype=np.int32)
    new_label[ids[order]] = np.arange(1, len(order) + 1, dtype=np.int32)
    labels.reshape(-1)[nodes] = new_label[flat[nodes]]
    return labels


def _merge_similar_colours(flat, ea, eb, chroma, dark, config):
    """Merge components that touch (3-D connected neighbours with different labels, i.e. split
    by a crease) when their mean chromaticities differ by less than
    ``config.merge_chroma_difference``; returns the relabelled flat component ids."""
    la, lb = flat[ea], flat[eb]
    touching = (la > 0) & (lb > 0) & (la != lb)
    if not touching.any():
        return flat
    n = int(flat.max()) + 1
    lit = (flat > 0) & ~dark
    counts = np.bincount(flat[lit], minlength=n).astype(np.float64)
    sums = [np.bincount(flat[lit], weights=chroma[lit, i], minlength=n) for i in range(3)]
    mean = np.stack(sums, axis=1).astype(np.float64) / np.maximum(counts, 1.0)[:, None]
    a, b = np.minimum(la[touching], lb[touching]), np.maximum(la[touching], lb[touching])
    pairs, contact = np.unique(a * n + b, return_counts=True)
    a, b = pairs // n, pairs % n
    similar = (
        (contact >= config.merge_min_contact_px)
        & (counts[a] > 0)
        & (counts[b] > 0)
        & (np.linalg.norm(mean[a] - mean[b], axis=1) < config.merge_chroma_difference)
    )
    if not similar.any():
        return flat
    graph = sparse.coo_matrix((np.ones(int(similar.sum()), np.int8), (a[similar], b[similar])), shape=(n, n))
    _, root = connected_components(graph, directed=False)
    root = root + 1
    root[0] = 0
    return root[flat]


_OFFSETS_8 = ((0, 1), (1, 0), (1, 1), (1, -1))


def _pair_slices(H: int, W: int, dv: int, du: int):
    """Slices ``a``, ``b`` such that ``x[b]`` is the neighbour at (+dv, +du) of ``x[a]``."""
    a = (slice(0, H - dv), slice(max(0, -du), W - max(0, du)))
    b = (slice(dv, H), slice(max(0, du), W - max(0, -du)))
    return a, b


def _grid_edges(pw, fg, thr, connectivity, chroma, dark, max_chroma):
    """Flat pixel indices (E,), (E,) of the connected neighbour pairs on the image grid."""
    H, W = fg.shape
    idx = np.arange(H * W).reshape(H, W)
    rows, cols = [], []
    for dv, du in _OFFSETS_8[: 2 if connectivity == 4 else 4]:
        a, b = _pair_slices(H, W, dv, du)
        keep = fg[a] & fg[b]
        keep &= _sqdist(pw[a], pw[b]) < np.minimum(thr[a], thr[b]) ** 2
        if chroma is not None:
            cut = np.linalg.norm(chroma[a] - chroma[b], axis=-1) > max_chroma
            keep &= ~(cut & ~dark[a] & ~dark[b])
        rows.append(idx[a][keep])
        cols.append(idx[b][keep])
    return np.concatenate(rows), np.concatenate(cols)


def _sqdist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared Euclidean distance along the last axis."""
    d = a - b
    return np.einsum("...i,...i->...", d, d)


def _shift(x: np.ndarray, dv: int, du: int, fill) -> np.ndarray:
    """``y[v, u] = x[v + dv, u + du]`` (``fill`` outside the image), for (H, W) or (H, W, C)."""
    shift = (-dv, -du) + (0,) * (x.ndim - 2)
    return ndimage.shift(x, shift, order=0, mode="constant", cval=fill, prefilter=False)


def _concave_creases(pw, fg, thr, cam_pos, radius, ratio):
    """(H, W) bool: pixels at the bottom of a concave valley of the surface seen by the camera.

    Along each of 4 image directions, pixel p with foreground neighbours at +-radius (on a
    continuous surface) is a crease pixel when it lies behind the chord between them, seen from
    the camera, by more than ``ratio`` times the chord length (two convex objects touching
    form such a valley; a flat or convex surface never does).
    """
    ray = pw - cam_pos
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True) + 1e-300
    out = np.zeros(fg.shape, dtype=bool)
    for dv, du in _OFFSETS_8:
        sv, su = dv * radius, du * radius
        p_minus, p_plus = _shift(pw, -sv, -su, np.nan), _shift(pw, sv, su, np.nan)
        ok = fg & _shift(fg, -sv, -su, False) & _shift(fg, sv, su, False)
        reach = 1.5 * radius * thr
        with np.errstate(invalid="ignore"):
            ok &= (_sqdist(p_plus, pw) < reach**2) & (_sqdist(p_minus, pw) < reach**2)
            chord = np.sqrt(_sqdist(p_plus, p_minus))
            behind = np.einsum("...i,...i->...", pw - 0.5 * (p_plus + p_minus), ray)
            out |= ok & (behind > ratio * chord)
    return out
