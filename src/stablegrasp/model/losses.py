"""L2G's four losses, on tensors in the normalised frame.

* simplification: how well the generated contacts cover the ground-truth contact region (squared
  distances: generated -> region mean and max, region -> generated mean);
* projection: the soft projection's sigma, which drives the projection sharp;
* prediction: each predicted grasp against the positive whose c1 is nearest its own (the positives
  counted in both contact orders): centre distance plus a weighted rotation angle;
* classification: binary cross-entropy of the classifier on ground-truth grasps.

The rotation angle respects the hand's symmetry: a two-finger hand turned half a turn about its
approach axis is the same grasp. It reaches the network only through cos theta: through the
contacts its gradient grows as 1 / width and pins a short predicted grasp (c2 starts next to c1),
while the centre error alone places the contacts.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

#: Below this norm a grasp axis is taken as vertical (as ``stablegrasp.grasp.DEGENERATE``).
DEGENERATE = 1e-9
#: Keeps acos and sqrt away from their infinite slopes at the ends of their domains.
ACOS_MARGIN = 1e-6
#: Distance standing in for "no such point" in masked nearest-neighbour searches.
FAR = 1e6
#: The hand's half turn about its approach axis Z (columns X, Y flip).
HALF_TURN = (-1.0, -1.0, 1.0)


def hand_frames(c1: torch.Tensor, c2: torch.Tensor, cos_theta: torch.Tensor) -> torch.Tensor:
    """The hand frames (..., 3, 3) of grasps c1, c2 (..., 3), cos_theta (...), as in ``grasp.py``."""
    d = c1 - c2
    x = d / d.norm(dim=-1, keepdim=True).clamp_min(DEGENERATE)
    x = torch.where(x[..., 2:3] < 0, -x, x)
    z_axis = torch.zeros_like(x)
    z_axis[..., 2] = 1.0
    x_axis = torch.zeros_like(x)
    x_axis[..., 0] = 1.0
    ty = torch.linalg.cross(z_axis, x)
    vertical = ty.norm(dim=-1, keepdim=True) < DEGENERATE
    ty = torch.where(vertical, torch.linalg.cross(x_axis, x), ty)
    ty = ty / ty.norm(dim=-1, keepdim=True).clamp_min(DEGENERATE)
    tz = torch.linalg.cross(x, ty)
    cos = cos_theta.clamp(-1.0, 1.0)[..., None]
    sin = torch.sqrt((1.0 - cos * cos).clamp_min(ACOS_MARGIN))
    approach = cos * ty + sin * tz
    y = torch.linalg.cross(approach, x)
    return torch.stack([x, y, approach], dim=-1)


def rotation_angle(ra: torch.Tensor, rb: torch.Tensor) -> torch.Tensor:
    """Angle (...) between hand frames (..., 3, 3), the smaller over the hand's half turn."""
    per_column = (ra * rb).sum(dim=-2)
    flip = per_column.new_tensor(HALF_TURN)
    traces = torch.stack([per_column.sum(-1), (per_column * flip).sum(-1)], dim=-1)
    cos = ((traces - 1.0) / 2.0).clamp(-1.0 + ACOS_MARGIN, 1.0 - ACOS_MARGIN)
    return torch.acos(cos).min(dim=-1).values


def _squared_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return ((a[:, :, None, :] - b[:, None, :, :]) ** 2).sum(-1)


def simplification_loss(generated: torch.Tensor, points: torch.Tensor,
                        region: torch.Tensor) -> torch.Tensor:
    """generated (B, M, 3), points (B, N, 3), region (B, N) bool: the contact region's points.

    Objects whose region is empty do not count.
    """
    d2 = _squared_distances(generated, points)
    has = region.any(dim=1)
    if not has.any():
        return generated.sum() * 0.0
    to_region = torch.where(region[:, None, :], d2, d2.new_tensor(FAR)).min(dim=2).values
    from_region = d2.min(dim=1).values
    per_object = (to_region.mean(1) + to_region.max(1).values
                  + (from_region * region).sum(1) / region.sum(1).clamp_min(1))
    return per_object[has].mean()


def prediction_loss(c1: torch.Tensor, c2: torch.Tensor, cos_theta: torch.Tensor,
                    gt_c1: torch.Tensor, gt_c2: torch.Tensor, gt_cos: torch.Tensor,
                    gt_mask: torch.Tensor, rotation_weight: float) -> torch.Tensor:
    """Predicted c1, c2 (B, M, 3), cos_theta (B, M) against the positives gt_c1, gt_c2 (B, P, 3),
    gt_cos (B, P) where gt_mask (B, P); both contact orders of each positive are candidates.
    """
    g1 = torch.cat([gt_c1, gt_c2], dim=1)
    g2 = torch.cat([gt_c2, gt_c1], dim=1)
    gc = torch.cat([gt_cos, gt_cos], dim=1)
    mask = torch.cat([gt_mask, gt_mask], dim=1)
    has = mask.any(dim=1)
    if not has.any():
        return c2.sum() * 0.0
    d2 = torch.where(mask[:, None, :], _squared_distances(c1.detach(), g1), c1.new_tensor(FAR))
    match = d2.argmin(dim=2)

    def pick(t: torch.Tensor) -> torch.Tensor:
        index = match if t.dim() == 2 else match[..., None].expand(-1, -1, t.shape[-1])
        return torch.gather(t, 1, index)

    m1, m2, mc = pick(g1), pick(g2), pick(gc)
    centre = ((c1 + c2) / 2.0 - (m1 + m2) / 2.0).norm(dim=-1)
    angle = rotation_angle(hand_frames(c1.detach(), c2.detach(), cos_theta),
                           hand_frames(m1, m2, mc))
    per_object = centre.mean(1) + rotation_weight * angle.mean(1)
    return per_object[has].mean()


def classification_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy of logits (B, G) against labels (B, G) in {0, 1}."""
    return F.binary_cross_entropy_with_logits(logits, labels.to(logits.dtype))
