"""Clustering stage of the depth segmentation (steps 4-5 of :mod:`policy.instance_segmentation`)
on an image crop: the 8-neighbour connectivity graph of foreground pixels, concave-crease
splitting, colour cuts and merges, connected components, small-component removal, ordering
by size, and the filling of no-return pixels surrounded by one object.

Inputs are (3, h, w) world-point planes [m] and (h, w) masks of one crop. The per-pixel tests
(neighbour distances, colour cuts, the crease chord, the dropout votes) run only on the pixels
they concern (foreground neighbour pairs, no-return pixels next to an object), gathered by
flat index in row-major order; image-wide steps (box filter, neighbour counts, dilations) are
sums of shifted slices, and the components come from
:func:`scipy.sparse.csgraph.connected_components`. ``tests/test_instance_segmentation.py``
holds the dense whole-image formulation as a reference, pixel for pixel.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from .segmentation_config import REFERENCE_PIXELS, DepthSegmentationConfig

__all__ = ["cluster_instances", "fill_dropouts"]

#: (dv, du) of the 8-neighbourhood, one per undirected neighbour pair (the first two: 4-neighbours).
_OFFSETS_8 = ((0, 1), (1, 0), (1, 1), (1, -1))
#: (dv, du) of all 8 neighbours of a pixel.
_RING_8 = tuple((dv, du) for dv in (-1, 0, 1) for du in (-1, 0, 1) if dv or du)


def fill_dropouts(labels: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Give a no-return pixel the label held by most of its valid 8-neighbours (if any).

    The label must outnumber the other labels together and, separately, the valid background
    neighbours, so dropouts along an object's silhouette are shared between it and the table.
    Neighbours outside the image do not vote; ties between labels go to the smaller label.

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
    # only a hole next to a labelled pixel can be won: vote there, on its 8 gathered neighbours
    near = holes & _dilate(labels > 0, 1, square=True)
    v, u = np.nonzero(near)
    if len(v) == 0:
        return labels
    lab = np.pad(np.where(valid, labels, K + 1), 1, constant_values=K + 1)  # K + 1: no vote
    neighbours = np.stack([lab[v + 1 + dv, u + 1 + du] for dv, du in _RING_8], axis=1)  # (N, 8)
    rows = np.arange(len(v))
    votes = np.bincount((rows[:, None] * (K + 2) + neighbours).reshape(-1), minlength=len(v) * (K + 2))
    votes = votes.reshape(len(v), K + 2)[:, : K + 1]  # votes[:, k]: valid neighbours labelled k
    best = votes[:, 1:].argmax(axis=1) + 1  # first maximum: the smallest label
    best_votes = votes[rows, best]
    wins = (best_votes > votes[:, 0]) & (2 * best_votes > votes[:, 1:].sum(axis=1))
    out = labels.copy()
    out[v[wins], u[wins]] = best[wins]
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
        pw: (3, h, w) world points of the crop [m], one plane per coordinate (x, y, z).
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
    planes = tuple(np.ascontiguousarray(pw[i], dtype=np.float64).reshape(-1) for i in range(3))  # 3 x (h * w,)
    # 4. connectivity graph on the image grid; optional concave-crease pixels split later
    focal = 0.5 * (abs(K[0, 0]) + abs(K[1, 1]))
    thr = np.maximum(config.connect_distance_m, config.connect_pixel_factor * z / focal).reshape(-1)  # (h * w,)
    chroma = dark = None
    if rgb is not None and (config.max_chroma_difference is not None or config.merge_chroma_difference is not None):
        # only foreground pixels are ever compared: chromaticity there, zeros elsewhere
        on = np.flatnonzero(fg)
        c = np.asarray(rgb).reshape(H * W, 3).take(on, axis=0).astype(np.float64)
        total = c.sum(axis=-1)
        c /= np.maximum(total, 1e-9)[:, None]
        chroma = tuple(np.zeros(H * W) for _ in range(3))
        for i in range(3):
            chroma[i][on] = c[:, i]
        dark = np.zeros(H * W, dtype=bool)
        dark[on] = total / 3.0 < config.chroma_min_intensity
    ea, eb = _grid_edges(
        planes, fg, thr, config.connectivity, None if config.max_chroma_difference is None else chroma, dark,
        config.max_chroma_difference,
    )
    crease = np.zeros((H, W), dtype=bool)
    if config.crease_ratio is not None:
        smooth_planes = planes
        smooth = round(config.crease_smooth_px * W_full / 640.0)
        if smooth > 0:  # box filter normalised over the seed pixels
            count = np.maximum(_box_sum(seed_fg.astype(np.float64), smooth), 1.0)
            smooth_planes = tuple(
                (_box_sum(np.where(seed_fg, pw[i], 0.0), smooth) / count).reshape(-1) for i in range(3)
            )
        crease = _concave_creases(smooth_planes, seed_fg, thr, cam_pos, radius, config.crease_ratio)
        if config.crease_min_neighbors > 0:  # isolated crease pixels are noise, lines are creases
            n_nb = _box_sum(crease.astype(np.uint8), 1) - crease  # crease 8-neighbours
            crease &= n_nb >= config.crease_min_neighbors
        if config.crease_dilate_px > 0:  # close pinholes in crease lines (4-neighbour steps)
            crease = seed_fg & _dilate(crease, config.crease_dilate_px, square=False)
    crease |= fringe
    flat_crease = crease.reshape(-1)
    seed_edge = ~flat_crease[ea] & ~flat_crease[eb]
    seeds = np.flatnonzero((fg & ~crease).reshape(-1))
    compact = np.full(H * W, -1, dtype=np.int64)
    compact[seeds] = np.arange(len(seeds))
    _, comp = connected_components(_graph(compact[ea[seed_edge]], compact[eb[seed_edge]], len(seeds)), directed=False)
    flat = np.zeros(H * W, dtype=np.int64)  # component id + 1, 0 = none
    flat[seeds] = comp + 1
    if crease.any():  # crease pixels join the component they connect to (breadth-first)
        _grow_labels(flat, ea[~seed_edge], eb[~seed_edge], grow)

    if chroma is not None and config.merge_chroma_difference is not None:
        flat = _merge_similar_colours(flat, ea, eb, chroma, dark, config)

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


def _graph(r: np.ndarray, c: np.ndarray, n: int) -> sparse.csr_matrix:
    """(n, n) CSR adjacency with an entry per edge ``r[k] -> c[k]`` (duplicates harmless).

    Built directly (rows ordered by a stable sort, which merges the already sorted runs of
    :func:`_grid_edges`), without the duplicate summing and index sorting of a COO conversion.
    """
    order = np.argsort(r, kind="stable")
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(r, minlength=n), out=indptr[1:])
    return sparse.csr_matrix((np.ones(len(r)), c[order], indptr), shape=(n, n))


def _grow_labels(flat: np.ndarray, ga: np.ndarray, gb: np.ndarray, steps: int) -> None:
    """Breadth-first growth of the labels ``flat`` (N,) (0 = none) over the edges ``ga``,
    ``gb`` (G,), in place, for at most ``steps`` steps.

    In every step an edge with one labelled end gives its label to the other end; where
    several edges reach one pixel, the last edge in order wins, edges giving from ``ga`` to
    ``gb`` being applied before those giving from ``gb`` to ``ga``. A labelled pixel keeps its
    label, so an edge whose two ends are labelled is dropped (the others keep their order).
    """
    for _ in range(steps):
        fa, fb = flat[ga], flat[gb]
        grow_b = (fa > 0) & (fb == 0)
        grow_a = (fb > 0) & (fa == 0)
        if not (grow_a.any() or grow_b.any()):
            break
        flat[gb[grow_b]] = fa[grow_b]
        flat[ga[grow_a]] = fb[grow_a]
        live = (flat[ga] == 0) | (flat[gb] == 0)
        ga, gb = ga[live], gb[live]


def _merge_similar_colours(flat, ea, eb, chroma, dark, config):
    """Merge components that touch (3-D connected neighbours with different labels, i.e. split
    by a crease) when their mean chromaticities differ by less than
    ``config.merge_chroma_difference``; returns the relabelled flat component ids.

    ``flat`` (N,) component ids (0 = none), ``ea``, ``eb`` (E,) edge ends, ``chroma`` 3 x (N,)
    chromaticity planes and ``dark`` (N,) bool of the flat pixels (read where ``flat > 0``)."""
    la, lb = flat[ea], flat[eb]
    touching = (la > 0) & (lb > 0) & (la != lb)
    if not touching.any():
        return flat
    n = int(flat.max()) + 1
    lit = (flat > 0) & ~dark
    counts = np.bincount(flat[lit], minlength=n).astype(np.float64)
    sums = [np.bincount(flat[lit], weights=chroma[i][lit], minlength=n) for i in range(3)]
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


def _pair_slices(H: int, W: int, dv: int, du: int):
    """Slices ``a``, ``b`` such that ``x[b]`` is the neighbour at (+dv, +du) of ``x[a]``."""
    a = (slice(0, H - dv), slice(max(0, -du), W - max(0, du)))
    b = (slice(dv, H), slice(max(0, du), W - max(0, -du)))
    return a, b


def _pairs(mask: np.ndarray, dv: int, du: int) -> np.ndarray:
    """Flat indices (row-major) of the pixels p of a (H, W) mask with ``mask[p]`` and
    ``mask[p + (dv, du)]`` (``dv >= 0``; pairs leaving the image are not listed)."""
    H, W = mask.shape
    a, b = _pair_slices(H, W, dv, du)
    both = np.zeros((H, W), dtype=bool)
    np.logical_and(mask[a], mask[b], out=both[a])
    return np.flatnonzero(both)


def _grid_edges(planes, fg, thr, connectivity, chroma, dark, max_chroma):
    """Flat pixel indices (E,), (E,) of the connected neighbour pairs on the (H, W) grid.

    ``planes`` 3 x (H * W,) point coordinates [m], ``thr`` (H * W,) connection distances [m],
    ``chroma`` 3 x (H * W,) / ``dark`` (H * W,) or None. Pairs come offset by offset of
    ``_OFFSETS_8``, each in row-major order of its first pixel."""
    H, W = fg.shape
    rows, cols = [], []
    for dv, du in _OFFSETS_8[: 2 if connectivity == 4 else 4]:
        ia = _pairs(fg, dv, du)
        ib = ia + (dv * W + du)
        keep = _sqdist(planes, ia, ib) < np.minimum(thr.take(ia), thr.take(ib)) ** 2
        if chroma is not None:
            cut = np.sqrt(_sqdist(chroma, ia, ib)) > max_chroma
            keep &= ~(cut & ~dark.take(ia) & ~dark.take(ib))
        rows.append(ia[keep])
        cols.append(ib[keep])
    return np.concatenate(rows), np.concatenate(cols)


def _sqdist(planes, ia: np.ndarray, ib: np.ndarray) -> np.ndarray:
    """(n,) squared Euclidean distances between the flat pixels ``ia`` and ``ib`` (n,) of the
    coordinate planes ``planes`` (3 x (N,))."""
    return _norm2([x.take(ia) for x in planes], [x.take(ib) for x in planes])


def _norm2(a, b=None) -> np.ndarray:
    """Squared Euclidean norm of ``a - b`` (or of ``a``), both given as 3 coordinate arrays."""
    total = None
    for i in range(len(a)):
        d = a[i] - b[i] if b is not None else a[i]
        d = d * d
        total = d if total is None else total + d
    return total


def _box_sum(x: np.ndarray, r: int) -> np.ndarray:
    """(..., H, W) sums of ``x`` over the (2r + 1) x (2r + 1) windows around each pixel of its
    last two axes (zeros outside the image), as two 1-D passes of shifted slices."""
    H, W = x.shape[-2:]
    padded = np.zeros(x.shape[:-2] + (H + 2 * r, W + 2 * r), dtype=x.dtype)
    padded[..., r : r + H, r : r + W] = x
    rows = padded[..., 0:W].copy()
    for k in range(1, 2 * r + 1):
        rows += padded[..., k : k + W]
    out = rows[..., 0:H, :].copy()
    for k in range(1, 2 * r + 1):
        out += rows[..., k : k + H, :]
    return out


def _dilate(mask: np.ndarray, iterations: int, square: bool) -> np.ndarray:
    """(H, W) bool dilation of ``mask`` by ``iterations`` steps to the 8 neighbours (``square``)
    or the 4 neighbours (the cross of :func:`scipy.ndimage.binary_dilation`); nothing enters
    from outside the image."""
    for _ in range(iterations):
        out = mask.copy()
        out[1:] |= mask[:-1]
        out[:-1] |= mask[1:]
        if square:
            mask = out.copy()
        out[:, 1:] |= mask[:, :-1]
        out[:, :-1] |= mask[:, 1:]
        mask = out
    return mask


def _concave_creases(planes, fg, thr, cam_pos, radius, ratio):
    """(H, W) bool: pixels at the bottom of a concave valley of the surface seen by the camera.

    Along each of 4 image directions, pixel p with foreground neighbours at +-radius (on a
    continuous surface) is a crease pixel when it lies behind the chord between them, seen from
    the camera, by more than ``ratio`` times the chord length (two convex objects touching
    form such a valley; a flat or convex surface never does).

    Args:
        planes: 3 x (H * W,) point coordinates [m] (read at ``fg`` pixels only).
        fg: (H, W) bool foreground; p and both chord ends must be foreground.
        thr: (H * W,) connection distances [m]; the chord ends lie within
            ``1.5 * radius * thr`` of p (a continuous surface).
        cam_pos: (3,) camera centre [m].
        radius: Chord half length [px].
        ratio: Depth of the valley behind the chord, as a fraction of the chord length [-].
    """
    H, W = fg.shape
    out = np.zeros(H * W, dtype=bool)
    for dv, du in _OFFSETS_8:
        sv, su = dv * radius, du * radius
        rv, ru = abs(sv), abs(su)
        if H <= 2 * rv or W <= 2 * ru:
            continue
        # the pixels p whose ends p -+ (sv, su) lie in the image, and all three in fg
        centre = (slice(rv, H - rv), slice(ru, W - ru))
        ok = np.zeros((H, W), dtype=bool)
        np.logical_and(fg[centre], fg[rv - sv : H - rv - sv, ru - su : W - ru - su], out=ok[centre])
        ok[centre] &= fg[rv + sv : H - rv + sv, ru + su : W - ru + su]
        ic = np.flatnonzero(ok)
        step = sv * W + su
        p = [x.take(ic) for x in planes]
        p_minus = [x.take(ic - step) for x in planes]
        p_plus = [x.take(ic + step) for x in planes]
        reach2 = (1.5 * radius * thr.take(ic)) ** 2
        ok = (_norm2(p_plus, p) < reach2) & (_norm2(p_minus, p) < reach2)
        chord = np.sqrt(_norm2(p_plus, p_minus))
        # (p - chord midpoint) . unit ray from the camera to p
        ray = [x - c for x, c in zip(p, cam_pos)]
        behind = sum((x - 0.5 * (a + b)) * r for x, a, b, r in zip(p, p_plus, p_minus, ray))
        behind /= np.sqrt(_norm2(ray)) + 1e-300
        out[ic[ok & (behind > ratio * chord)]] = True
    return out.reshape(H, W)
