"""The ZeroGrasp training loss (paper Sec. 3.2 and appendix).

    L = w_occ * sum_levels BCE(split logits, target occupancy)          (mean per level)
      + w_nrm * L1(normal) + w_sdf * L1(sdf)                             (target surface voxels)
      + w_s * BCE(graspness logit, executed graspness)                   (voxels with evidence)
      + w_q * CE(quality bins) + w_a * [(1 - cos approach) + CE(in-plane angle bins)]
      + w_w * CE(width bins) + w_d * CE(depth bins)                      (voxels with a successful try's grasp)
      + w_kl(step) * sum_d max(free, mean_objects KL_d(E || P))           (free bits per z dimension)

Graspness is a soft-target binary cross entropy on the voxels where executed tries give
evidence (``grasp_evidence > 0``); voxels without evidence are unknown, not "no grasp", and do
not enter the loss. Quality, in-plane angle, width and depth are classified over bins
(:mod:`policy.model.grasp_bins`) as in the paper; the approach is regressed (cosine). A voxel's
in-plane angle target is the angle of its closing direction about its own target approach; the
prediction's angle bins are read about the predicted approach, so a good angle needs a good
approach. ``w_kl(step)`` grows linearly from 0 to ``kl_weight`` over ``kl_anneal_steps`` and
restarts every ``kl_cycle_steps`` (cyclical annealing); ``free = kl_free_nats`` (free bits). The
logged ``kl`` is the plain KL (mean over objects), ``kl_objective`` the free-bits term in the total. ``kl_active_dims`` (logged, not in the
total) counts the z dimensions whose batch-mean KL exceeds 0.01 nat: 0 means the posterior
collapsed onto the prior.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from .config import ModelConfig
from .grasp_bins import inplane_angle, value_to_bin

__all__ = ["kl_weight_at", "zerograsp_loss"]


def kl_weight_at(config: ModelConfig, step: int | None) -> float:
    """Annealed KL weight at optimisation ``step`` (None: fully annealed): a linear ramp over
    ``kl_anneal_steps``, restarted every ``kl_cycle_steps`` (cyclical annealing; 0 = one ramp)."""
    if step is None or config.kl_anneal_steps <= 0:
        return config.kl_weight
    s = step % config.kl_cycle_steps if config.kl_cycle_steps > 0 else step
    return config.kl_weight * min(1.0, s / config.kl_anneal_steps)


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``x`` (M,) over ``mask`` (M,) bool; 0 (with a gradient path) when empty."""
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp(min=1.0)


def _masked_ce(logits: torch.Tensor, value: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Cross entropy of binned ``logits`` (M, n) against ``value`` (M,) in [0, 1], mean over ``mask``."""
    return _masked_mean(F.cross_entropy(logits, value_to_bin(value, logits.shape[1]), reduction="none"), mask)


def zerograsp_loss(pred: dict, batch, config: ModelConfig, step: int | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Total loss and its terms.

    Args:
        pred: Output of :class:`policy.model.network.ZeroGraspNet` decoded along the target
            octree (``grow=False``).
        batch: The :class:`policy.model.octree_input.OctreeBatch` with targets.
        config: Model configuration (weights).
        step: Optimisation step for the KL annealing (None: full weight).

    Returns:
        ``(total, terms)``: ``terms`` holds every unweighted term (``occ_<level>``, ``occ``,
        ``normal``, ``sdf``, ``graspness``, ``quality``, ``angle``, ``width``, ``depth``,
        ``kl`` when the CVAE is used) and ``total``, all scalar tensors.
    """
    if batch.targets is None:
        raise ValueError("the batch has no targets: build it with with_targets=True")
    tg = batch.targets
    terms: dict[str, torch.Tensor] = {}
    occ = []
    for d, logit in pred["logits"].items():
        target = tg["occupancy"][d]
        if logit.shape != target.shape:
            raise ValueError(f"logits at level {d}: expected shape {tuple(target.shape)} (target octree), found {tuple(logit.shape)}; decode with grow=False")
        terms[f"occ_{d}"] = F.binary_cross_entropy_with_logits(logit, target)
        occ.append(terms[f"occ_{d}"])
    terms["occ"] = torch.stack(occ).sum()

    idx = batch.octree_gt.nempty_index(config.depth)  # target surface voxels, in target order
    p = {k: pred[k][idx] for k in ("sdf", "normal", "graspness_logit", "quality_logits", "approach", "angle_logits",
                                   "depth_logits", "width_logits")}
    terms["normal"] = (p["normal"] - tg["normal"]).abs().sum(1).mean()
    terms["sdf"] = (p["sdf"] - tg["sdf"]).abs().mean()
    known = tg["grasp_evidence"] > 0
    bce = F.binary_cross_entropy_with_logits(p["graspness_logit"], tg["graspness"], reduction="none")
    terms["graspness"] = _masked_mean(bce, known)
    g = tg["grasp_mask"]
    terms["quality"] = _masked_ce(p["quality_logits"], tg["quality"], g)
    cos_a = (p["approach"] * tg["approach"]).sum(1)
    angle = inplane_angle(tg["approach"], tg["closing"]) / math.pi  # [0, 1)
    terms["angle"] = _masked_mean(1 - cos_a, g) + _masked_ce(p["angle_logits"], angle, g)
    terms["width"] = _masked_ce(p["width_logits"], tg["width"], g)
    terms["depth"] = _masked_ce(p["depth_logits"], tg["depth"], g)

    w = config
    total = (w.occ_weight * terms["occ"] + w.normal_weight * terms["normal"] + w.sdf_weight * terms["sdf"]
             + w.graspness_weight * terms["graspness"] + w.quality_weight * terms["quality"]
             + w.angle_weight * terms["angle"] + w.width_weight * terms["width"] + w.depth_weight * terms["depth"])
    if "kl" in pred:
        terms["kl"] = pred["kl"].mean()
        per_dim = pred["kl_per_dim"].mean(0)
        terms["kl_objective"] = per_dim.clamp(min=config.kl_free_nats).sum()
        terms["kl_active_dims"] = (per_dim.detach() > 0.01).sum().to(terms["kl"].dtype)
        total = total + kl_weight_at(config, step) * terms["kl_objective"]
    terms["total"] = total
    return total, terms
