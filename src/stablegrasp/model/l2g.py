"""L2G: the contact sampler, the grasp regressor and the grasp classifier on the DeCo encoder.

From a cloud ``(B, N, 3)`` in the normalised frame the network generates M first contacts (a
SampleNet-style MLP on the global descriptor, softly projected onto the cloud while training and
snapped to the nearest cloud point at inference), regresses for each the second contact and the
cosine of the approach angle from the features of its K nearest cloud points, and scores each
grasp with the classifier.

Two choices differ from L2G and are made so that a small CPU budget learns faster: the regressor
predicts c2 as an offset from c1 (the grasp's width vector, which does not depend on where the
object lies), and the soft projection's temperature starts near its floor rather than at 1.
"""

from __future__ import annotations

import torch
from torch import nn

from stablegrasp.model.deco import DeCoEncoder, gather, knn, require_sizes, require_widths
from stablegrasp.params import finite_number

#: Floor of the soft projection's sigma (SampleNet / L2G).
MIN_SIGMA = 0.01
#: Largest |c2 - c1| the regressor can output, in the normalised frame (the unit sphere's diameter).
MAX_WIDTH = 2.0


def _mlp(sizes: list[int], final_activation: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or final_activation:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class NeighbourhoodAggregation(nn.Module):
    """A learned weighted sum over the K neighbours (sorted nearest first): (..., K, C) -> (..., C)."""

    def __init__(self, k: int):
        super().__init__()
        self.weights = nn.Parameter(torch.full((k,), 1.0 / k))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.einsum("...kc,k->...c", x, self.weights)


class ContactSampler(nn.Module):
    """Generates M points from the global descriptor and projects them onto the cloud.

    descriptor : (B, F + G) -> generated (B, M, 3); :meth:`project` makes each a softmax-weighted
    mean of its nearest cloud points, weights exp(-d^2 / sigma), sigma = max(t^2, 0.01).
    """

    def __init__(self, in_dim: int, candidates: int, hidden: tuple[int, ...],
                 projection_neighbours: int, initial_temperature: float):
        super().__init__()
        self.mlp = _mlp([in_dim, *hidden, 3 * candidates])
        self.temperature = nn.Parameter(torch.tensor(float(initial_temperature)))
        self.candidates = candidates
        self.projection_neighbours = projection_neighbours

    def forward(self, descriptor: torch.Tensor) -> torch.Tensor:
        return self.mlp(descriptor).view(-1, self.candidates, 3)

    def sigma(self) -> torch.Tensor:
        return torch.clamp(self.temperature ** 2, min=MIN_SIGMA)

    def project(self, generated: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """generated (B, M, 3), points (B, N, 3) -> projected (B, M, 3)."""
        idx = knn(points, self.projection_neighbours, queries=generated)
        near = gather(points, idx)
        d2 = ((near - generated[:, :, None, :]) ** 2).sum(-1)
        w = torch.softmax(-d2 / self.sigma(), dim=-1)
        return (w[..., None] * near).sum(2)


class GraspRegressor(nn.Module):
    """Neighbourhood features (B, M, K, F) of c1 (B, M, 3) -> c2 (B, M, 3), cos theta (B, M)."""

    def __init__(self, feature_dim: int, k: int):
        super().__init__()
        self.aggregate = NeighbourhoodAggregation(k)
        self.shared = nn.Sequential(nn.Linear(feature_dim, feature_dim), nn.ReLU())
        self.offset = _mlp([feature_dim, 256, 3])
        self.cos = _mlp([feature_dim, 256, 1])

    def forward(self, neighbourhood: torch.Tensor, c1: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.shared(self.aggregate(neighbourhood))
        c2 = c1 + MAX_WIDTH * torch.tanh(self.offset(h))
        return c2, torch.tanh(self.cos(h)).squeeze(-1)


class GraspClassifier(nn.Module):
    """Grasp quality logits (B, G) from neighbourhood features (B, G, K, F) of c1, c2 and cos theta."""

    def __init__(self, feature_dim: int, k: int):
        super().__init__()
        self.encode = _mlp([4, 64, feature_dim])
        self.aggregate = NeighbourhoodAggregation(k)
        self.head = _mlp([feature_dim, 512, 256, 1])

    def forward(self, neighbourhood: torch.Tensor, c2: torch.Tensor,
                cos_theta: torch.Tensor) -> torch.Tensor:
        grasp = self.encode(torch.cat([c2, cos_theta[..., None]], dim=-1))
        h = self.aggregate(neighbourhood + grasp[:, :, None, :])
        return self.head(torch.relu(h)).squeeze(-1)


class L2G(nn.Module):
    """The whole predictor. Every constructor argument is JSON-serialisable (``models/l2g.json``).

    ``forward(points (B, N, 3))`` returns ``c1 (B, M, 3)``, ``c2 (B, M, 3)``, ``cos_theta (B, M)``,
    ``score (B, M)`` in [0, 1], and, while training, ``generated (B, M, 3)`` (before projection);
    in eval mode c1 are cloud points and ``c1_index (B, M)`` their indices.
    """

    def __init__(self, feature_dim: int = 128, candidates: int = 50, neighbours: int = 20,
                 projection_neighbours: int = 10, initial_temperature: float = 0.1,
                 sampler_hidden: tuple[int, ...] = (256, 256, 256),
                 local_widths: tuple[int, ...] = (33, 66, 99), local_blocks: int = 2,
                 local_k: int = 8, local_rank: int = 33,
                 global_widths: tuple[int, ...] = (64, 64, 128, 256), global_k: int = 24,
                 global_dim: int = 1024, graph: str = "static", global_points: int = 0):
        super().__init__()
        require_sizes(candidates=candidates, neighbours=neighbours,
                      projection_neighbours=projection_neighbours)
        require_widths(sampler_hidden=sampler_hidden)
        if not finite_number(initial_temperature):
            raise ValueError(f"initial_temperature must be a finite number, "
                             f"got {initial_temperature!r}")
        self.encoder = DeCoEncoder(feature_dim, local_widths, local_blocks, local_k, local_rank,
                                   global_widths, global_k, global_dim, graph, global_points)
        self.sampler = ContactSampler(feature_dim + global_dim, candidates, tuple(sampler_hidden),
                                      projection_neighbours, initial_temperature)
        self.regressor = GraspRegressor(feature_dim, neighbours)
        self.classifier = GraspClassifier(feature_dim, neighbours)
        self.neighbours = neighbours

    @property
    def fewest_points(self) -> int:
        """The smallest cloud the network takes (its encoder's, and every contact's neighbours)."""
        return max(self.encoder.fewest_points, self.neighbours,
                   self.sampler.projection_neighbours)

    def encode(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """points (B, N, 3) -> features (B, N, F), global (B, G), generated contacts (B, M, 3)."""
        f, g = self.encoder(points)
        generated = self.sampler(torch.cat([f.amax(dim=1), g], dim=-1))
        return f, g, generated

    def neighbourhood(self, c1: torch.Tensor, points: torch.Tensor,
                      features: torch.Tensor) -> torch.Tensor:
        """Features (B, Q, K, F) of the K cloud points nearest each of c1 (B, Q, 3)."""
        return gather(features, knn(points, self.neighbours, queries=c1))

    def snap(self, generated: torch.Tensor, points: torch.Tensor
             ) -> tuple[torch.Tensor, torch.Tensor]:
        """Nearest cloud point of each generated point: (c1 (B, M, 3), index (B, M))."""
        idx = knn(points, 1, queries=generated)
        return gather(points, idx)[:, :, 0, :], idx[..., 0]

    def score(self, c1: torch.Tensor, c2: torch.Tensor, cos_theta: torch.Tensor,
              points: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """Classifier logits (B, Q) of grasps c1, c2 (B, Q, 3), cos_theta (B, Q)."""
        return self.classifier(self.neighbourhood(c1, points, features), c2, cos_theta)

    def forward(self, points: torch.Tensor) -> dict[str, torch.Tensor]:
        f, _, generated = self.encode(points)
        out: dict[str, torch.Tensor] = {}
        if self.training:
            c1 = self.sampler.project(generated, points)
            out["generated"] = generated
        else:
            c1, out["c1_index"] = self.snap(generated, points)
        nbr = self.neighbourhood(c1, points, f)
        c2, cos_theta = self.regressor(nbr, c1)
        out.update(c1=c1, c2=c2, cos_theta=cos_theta,
                   score=torch.sigmoid(self.classifier(nbr, c2, cos_theta)))
        return out
