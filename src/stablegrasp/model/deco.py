"""The DeCo encoder: a local denoising graph-conv branch and a global DGCNN branch, fused per point.

Points come in as ``(B, N, 3)`` in the normalised frame; the encoder returns per-point features
``(B, N, F)`` (F = 128) and the global descriptor ``(B, G)`` (G = 1024). Both branches keep the
channel axis last so that neighbour gathers are plain indexing.

Two linear identities keep the cost per point, not per edge: an EdgeConv weight applied to
``[x_j - x_i, x_i]`` equals ``A x_j + B x_i`` (so A and B act on points before the gather), and the
low-rank edge operator of the graph convolution, ``U diag(P e) Q``, sums over neighbours before
``U``. Two choices trade DGCNN's letter for speed (inference within 100 ms a cloud on one core):
the EdgeConv's batch norm and LeakyReLU come after the max over neighbours (the same function
wherever the norm's scale is positive, since both are then monotone per channel), and with
``graph="static"`` every layer reuses one k-NN graph of the xyz points instead of rebuilding it
in feature space (``graph="dynamic"`` is DGCNN's and DeCo's way). The static graphs are built
per branch (k of each) on the points that branch sees. The pretext heads (denoising, contrast) used by :mod:`stablegrasp.model.pretraining` live
here with the branches they train.
"""

from __future__ import annotations

import contextlib
import contextvars
from typing import Any, Iterator

import numpy as np
import torch
from numba import njit
from scipy.spatial import cKDTree
from torch import nn

from stablegrasp.params import integer

#: LeakyReLU slope of DeCo and DGCNN.
LEAKY_SLOPE = 0.2
#: Width of the exponential damping of graph-conv messages, exp(-|e|^2 / EDGE_DAMPING).
EDGE_DAMPING = 10.0
#: How the encoder's neighbour graphs are built (see the module docstring).
GRAPHS = ("static", "dynamic")


def require_sizes(least: int = 1, **sizes: Any) -> None:
    """A ValueError naming the first of ``sizes`` that is not an integer >= ``least``."""
    for name, value in sizes.items():
        if not (integer(value) and value >= least):
            raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")


def require_widths(**widths: Any) -> None:
    """A ValueError naming the first of ``widths`` that is not a non-empty list of layer widths."""
    for name, value in widths.items():
        if not (isinstance(value, (list, tuple)) and value
                and all(integer(w) and w >= 1 for w in value)):
            raise ValueError(f"{name} must be a non-empty list of integers >= 1, got {value!r}")


#: Inside :func:`inference_kernels`: compiled paths for the encoder at inference.
_INFERENCE_KERNELS = contextvars.ContextVar("inference_kernels", default=False)


@contextlib.contextmanager
def inference_kernels() -> Iterator[None]:
    """Inside the block, and only where no autograd is recorded on a CPU tensor, the encoder takes
    two compiled paths that compute the same function as the dense one up to float32 rounding
    (inference only: training and validation keep the dense path, bit for bit):

    * :func:`knn` of a point set with itself (``exclude_self``, 3 channels) uses scipy's k-d tree:
      the same neighbours, nearest first, up to ties within float32 rounding, in a fifth of the
      time of the dense distance matrix on 2000 points;
    * :class:`GraphConv` sums its messages in one numba loop over the edges
      (:func:`_graph_messages`) instead of building four ``(B, N, k, C)`` edge tensors.
    """
    token = _INFERENCE_KERNELS.set(True)
    try:
        yield
    finally:
        _INFERENCE_KERNELS.reset(token)


def _compiled(*tensors: torch.Tensor) -> bool:
    """Whether :func:`inference_kernels` applies to these tensors here."""
    return (_INFERENCE_KERNELS.get() and not torch.is_grad_enabled()
            and all(t.device.type == "cpu" for t in tensors))


def _tree_knn(x: torch.Tensor, k: int) -> torch.Tensor:
    """:func:`knn` of ``x`` ``(B, N, 3)`` with itself, ``exclude_self``, by a k-d tree per cloud."""
    out = np.empty((x.shape[0], x.shape[1], k), dtype=np.int64)
    for b, cloud in enumerate(x.detach().numpy().astype(np.float64)):
        _, idx = cKDTree(cloud).query(cloud, k=k + 1)
        # Drop each point itself (wherever a repeated point put it), else the farthest.
        is_self = idx == np.arange(len(cloud))[:, None]
        is_self[~is_self.any(axis=1), -1] = True
        out[b] = idx[~is_self].reshape(len(cloud), k)
    return torch.from_numpy(out)


def knn(x: torch.Tensor, k: int, queries: torch.Tensor | None = None,
        exclude_self: bool = False) -> torch.Tensor:
    """Indices ``(B, Q, k)`` of the k nearest rows of ``x`` ``(B, N, C)``, nearest first.

    queries : ``(B, Q, C)``, default ``x``. With ``exclude_self`` (queries = x) a point is never its
    own neighbour, even when the cloud holds repeated points.
    """
    if (queries is None and exclude_self and x.shape[-1] == 3 and k < x.shape[1]
            and _compiled(x)):
        return _tree_knn(x, k)
    q = x if queries is None else queries
    # |q|^2 is the same along a row, so |x_j|^2 - 2 q.x_j orders the neighbours as well.
    d = torch.baddbmm((x * x).sum(-1)[:, None, :], q, x.transpose(1, 2), alpha=-2.0)
    if exclude_self:
        d.diagonal(dim1=1, dim2=2).fill_(float("inf"))
    return d.topk(k, dim=-1, largest=False, sorted=True).indices


def neighbour_max(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Channel-wise max of ``x`` (B, N, C) over the neighbours ``idx`` (B, Q, k): (B, Q, C).

    While training, the maxima are located without autograd and then gathered with it, so the
    backward pass touches (B, Q, C) values instead of the (B, Q, k, C) edge tensor.
    """
    if not (torch.is_grad_enabled() and x.requires_grad):
        return gather(x, idx).amax(dim=2)
    with torch.no_grad():
        arg = gather(x, idx).max(dim=2).indices
    return torch.gather(x, 1, torch.gather(idx, 2, arg))


def gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Rows of ``x`` ``(B, N, C)`` at ``idx`` ``(B, Q, k)``: returns ``(B, Q, k, C)``."""
    b, n, c = x.shape
    flat = idx + torch.arange(b, device=idx.device).view(b, 1, 1) * n
    return x.reshape(b * n, c).index_select(0, flat.reshape(-1)).view(*idx.shape, c)


@njit(cache=True, fastmath={"reassoc", "contract"}, error_model="numpy")
def _graph_messages(h, idx, ph, qh, damping):
    """``sum_j exp(-|h_j - h_i|^2 / damping) (ph_j - ph_i) qh_j`` over the neighbours j of i.

    h : (B, N, C), idx : (B, N, k), ph and qh : (B, N, r), float32; returns (B, N, r) float32.
    The squared distances and the sums accumulate in float64.
    """
    b_count, n, c = h.shape
    k = idx.shape[2]
    r = ph.shape[2]
    out = np.zeros((b_count, n, r), dtype=np.float32)
    acc = np.empty(r, dtype=np.float64)
    for b in range(b_count):
        for i in range(n):
            acc[:] = 0.0
            for jj in range(k):
                j = idx[b, i, jj]
                e2 = 0.0
                for ch in range(c):
                    d = np.float64(h[b, j, ch]) - np.float64(h[b, i, ch])
                    e2 += d * d
                w = np.exp(-e2 / damping)
                for q in range(r):
                    acc[q] += w * (np.float64(ph[b, j, q]) - np.float64(ph[b, i, q])) * qh[b, j, q]
            for q in range(r):
                out[b, i, q] = acc[q]
    return out


class GraphConv(nn.Module):
    """One GPDNet-style graph convolution at width C with a rank-r edge-conditioned operator.

    The message from neighbour j to point i is ``exp(-|e|^2/10) U diag(P e) Q h_j`` with
    ``e = h_j - h_i``; with the self-loop ``W h_i`` the k + 1 terms are averaged, a bias added and
    LeakyReLU applied. The damping weights are constants of the graph, like the neighbours
    themselves (no gradient flows through them, which halves the backward pass).
    """

    def __init__(self, width: int, rank: int):
        super().__init__()
        self.p = nn.Linear(width, rank, bias=False)
        self.q = nn.Linear(width, rank, bias=False)
        self.u = nn.Linear(rank, width, bias=False)
        self.self_loop = nn.Linear(width, width, bias=False)
        self.bias = nn.Parameter(torch.zeros(width))
        self.act = nn.LeakyReLU(LEAKY_SLOPE)

    def forward(self, h: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """h : (B, N, C), idx : (B, N, k) neighbours; returns (B, N, C)."""
        k = idx.shape[-1]
        ph, qh = self.p(h), self.q(h)
        if _compiled(h) and h.dtype == torch.float32:
            messages = torch.from_numpy(_graph_messages(
                h.contiguous().numpy(), idx.contiguous().numpy(), ph.contiguous().numpy(),
                qh.contiguous().numpy(), EDGE_DAMPING))
        else:
            with torch.no_grad():
                e2 = ((gather(h, idx) - h[:, :, None, :]) ** 2).sum(-1, keepdim=True)
            pe = gather(ph, idx) - ph[:, :, None, :]
            messages = (torch.exp(-e2 / EDGE_DAMPING) * pe * gather(qh, idx)).sum(2)
        return self.act((self.u(messages) + self.self_loop(h)) / (k + 1) + self.bias)


class LocalBranch(nn.Module):
    """DeCo's local (denoising) branch: a point MLP then residual blocks of graph convolutions.

    points (B, N, 3) -> features (B, N, widths[-1]).
    """

    def __init__(self, widths: tuple[int, ...] = (33, 66, 99), blocks: int = 2,
                 layers_per_block: int = 3, k: int = 8, rank: int = 33):
        super().__init__()
        mlp, previous = [], 3
        for w in widths:
            mlp += [nn.Linear(previous, w), nn.LeakyReLU(LEAKY_SLOPE)]
            previous = w
        self.mlp = nn.Sequential(*mlp)
        self.blocks = nn.ModuleList(
            nn.ModuleList(GraphConv(previous, rank) for _ in range(layers_per_block))
            for _ in range(blocks))
        self.k = k
        self.width = previous

    def forward(self, points: torch.Tensor, graph: torch.Tensor | None = None) -> torch.Tensor:
        """points (B, N, 3); graph (B, N, >= k) fixed neighbours, or None to build them per block."""
        h = self.mlp(points)
        for block in self.blocks:
            idx = knn(h, self.k, exclude_self=True) if graph is None else graph[..., :self.k]
            out = h
            for layer in block:
                out = layer(out, idx)
            h = h + out
        return h


class EdgeConv(nn.Module):
    """A DGCNN EdgeConv: ``LeakyReLU(BN(max_j W [x_j - x_i, x_i]))`` over k neighbours.

    x : (B, N, C_in), idx : (B, N, k) -> (B, N, C_out).
    """

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.neighbour = nn.Linear(c_in, c_out, bias=False)
        self.centre = nn.Linear(c_in, c_out, bias=False)
        self.norm = nn.BatchNorm1d(c_out)
        self.act = nn.LeakyReLU(LEAKY_SLOPE)

    def forward(self, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        a = self.neighbour(x)
        h = neighbour_max(a, idx) + self.centre(x) - a
        b, n, c = h.shape
        return self.act(self.norm(h.reshape(b * n, c))).reshape(b, n, c)


class GlobalBranch(nn.Module):
    """DeCo's global (contrastive) branch, DGCNN: points (B, N, 3) -> descriptor (B, out_dim).

    Each EdgeConv rebuilds its k-NN graph in its input space (the first in xyz); the layers'
    outputs are concatenated, lifted by a 1x1 conv to ``out_dim`` and max-pooled over the points.
    """

    def __init__(self, widths: tuple[int, ...] = (64, 64, 128, 256), k: int = 24,
                 out_dim: int = 1024):
        super().__init__()
        layers, previous = [], 3
        for w in widths:
            layers.append(EdgeConv(previous, w))
            previous = w
        self.layers = nn.ModuleList(layers)
        self.lift = nn.Linear(sum(widths), out_dim, bias=False)
        self.norm = nn.BatchNorm1d(out_dim)
        self.act = nn.LeakyReLU(LEAKY_SLOPE)
        self.k = k
        self.out_dim = out_dim

    def forward(self, points: torch.Tensor, graph: torch.Tensor | None = None) -> torch.Tensor:
        """points (B, N, 3); graph (B, N, >= k) fixed neighbours, or None to rebuild per layer."""
        x, outs = points, []
        for layer in self.layers:
            idx = knn(x, self.k, exclude_self=True) if graph is None else graph[..., :self.k]
            x = layer(x, idx)
            outs.append(x)
        h = self.lift(torch.cat(outs, dim=-1))
        b, n, c = h.shape
        h = self.act(self.norm(h.reshape(b * n, c))).reshape(b, n, c)
        return h.amax(dim=1)


class DeCoEncoder(nn.Module):
    """Both branches and their fusion: points (B, N, 3) -> (features (B, N, F), global (B, G)).

    Fusion: a 1x1 conv of the local features plus a linear map of the global descriptor broadcast
    over the points, summed, LeakyReLU. The global branch, which only yields the max-pooled
    descriptor, may see a subset of ``global_points`` points (0: all), as DGCNN classifies shapes
    from 1024.
    """

    def __init__(self, feature_dim: int = 128, local_widths: tuple[int, ...] = (33, 66, 99),
                 local_blocks: int = 2, local_k: int = 8, local_rank: int = 33,
                 global_widths: tuple[int, ...] = (64, 64, 128, 256), global_k: int = 24,
                 global_dim: int = 1024, graph: str = "static", global_points: int = 0):
        super().__init__()
        if graph not in GRAPHS:
            raise ValueError(f"graph must be one of {GRAPHS}, not {graph!r}")
        require_widths(local_widths=local_widths, global_widths=global_widths)
        require_sizes(feature_dim=feature_dim, local_blocks=local_blocks, local_k=local_k,
                      local_rank=local_rank, global_k=global_k, global_dim=global_dim)
        require_sizes(0, global_points=global_points)
        if 0 < global_points <= global_k:
            raise ValueError(f"global_points ({global_points}) must be 0 (all) or more than "
                             f"global_k ({global_k})")
        self.graph = graph
        self.global_points = global_points
        self.local = LocalBranch(tuple(local_widths), local_blocks, 3, local_k, local_rank)
        self.glob = GlobalBranch(tuple(global_widths), global_k, global_dim)
        self.fuse_local = nn.Linear(self.local.width, feature_dim)
        self.fuse_global = nn.Linear(global_dim, feature_dim, bias=False)
        self.act = nn.LeakyReLU(LEAKY_SLOPE)
        self.feature_dim = feature_dim
        self.global_dim = global_dim

    @property
    def fewest_points(self) -> int:
        """The smallest cloud the encoder takes: each branch's k neighbours besides the point."""
        return max(self.local.k, self.glob.k) + 1

    def local_features(self, points: torch.Tensor) -> torch.Tensor:
        """The local branch on points (B, N, 3): (B, N, local width)."""
        static = self.graph == "static"
        return self.local(points, knn(points, self.local.k, exclude_self=True) if static else None)

    def global_descriptor(self, points: torch.Tensor) -> torch.Tensor:
        """The global branch on ``global_points`` of points (B, N, 3), evenly strided: (B, G)."""
        n = points.shape[1]
        if 0 < self.global_points < n:
            pick = torch.linspace(0, n - 1, self.global_points, device=points.device).long()
            points = points[:, pick]
        static = self.graph == "static"
        return self.glob(points, knn(points, self.glob.k, exclude_self=True) if static else None)

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        g = self.global_descriptor(points)
        f = self.act(self.fuse_local(self.local_features(points)) + self.fuse_global(g)[:, None, :])
        return f, g


class DenoiseHead(nn.Module):
    """Pretext head of the local branch: features (B, N, C) -> displacement (B, N, 3) to clean."""

    def __init__(self, width: int):
        super().__init__()
        self.out = nn.Linear(width, 3)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.out(features)


class ContrastHead(nn.Module):
    """Pretext head of the global branch (SimCLR projection): (B, G) -> unit vectors (B, D)."""

    def __init__(self, global_dim: int, hidden: int = 512, out_dim: int = 128):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(global_dim, hidden), nn.ReLU(), nn.Linear(hidden, out_dim))

    def forward(self, g: torch.Tensor) -> torch.Tensor:
        return nn.functional.normalize(self.mlp(g), dim=-1)
