"""Grasps from a trained L2G network: loading a model file and predicting on a user's cloud.

:class:`Predictor` wraps the network of :mod:`stablegrasp.model` with everything around it that a
caller should not have to know: the cloud's distinct points are taken in their canonical order
(:func:`stablegrasp.loader.canonical_rows`), resampled to the network's N points with a fixed
random stream (so the same points, in any order and any repeated, give the same grasps),
normalised to the unit sphere, run through the network under ``torch.inference_mode``, and the
candidates are mapped back to the input's frame and units. Each first contact c1 is snapped by
the network to its nearest cloud point (as L2G does at inference; eval mode returns its index).

Two orders are on offer. With a :class:`~stablegrasp.refinement.RefinementConfig` whose
``refine`` is on (``predict.refine``, the default), the candidates are checked by the analytic
stability S on the cloud and a short local search (:mod:`stablegrasp.refinement`; the cloud must
then be in metres, since S is not scale-free), and come back by S, each grasp carrying its S.
Without it they come back in the network's own order (its classifier's score), candidates whose
snapped c1 repeats a better-scored one dropped. Grasps are :class:`stablegrasp.grasp.Grasp`,
best first.
"""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
import torch

from stablegrasp.errors import InputError
from stablegrasp.grasp import DEGENERATE, Grasp
from stablegrasp.loader import canonical_rows
from stablegrasp.model import denormalise, normalise, resample
from stablegrasp.model.deco import inference_kernels
from stablegrasp.model.weights import load_l2g
from stablegrasp.params import REPO_ROOT, load_params, rng
from stablegrasp.refinement import RefinementConfig, check_candidates
from stablegrasp.storage import regular_file

#: The model this checkout's pipeline trains (stage ``train``).
DEFAULT_MODEL = REPO_ROOT / "models" / "l2g.pt"
#: The network's cloud size when its ``l2g.json`` does not say (the paper's N).
DEFAULT_POINTS = 2000
#: The names of the random stream that resamples a cloud, under ``base.seed``.
RESAMPLE_STREAM = ("inference", "resample")


def metadata_path(model_path: str | Path) -> Path:
    """The ``l2g.json`` that describes the state dict at ``model_path`` (same name, ``.json``)."""
    return Path(model_path).with_suffix(".json")


@dataclass
class Predictor:
    """A trained network ready to predict.

    net : the L2G ``nn.Module`` (in eval mode); forward maps ``(B, N, 3)`` float32 normalised
        points to a dict of which the predictor reads, for M candidates: ``c1_index`` ``(B, M)``
        (c1 snapped to a cloud point, its index), ``c2`` ``(B, M, 3)``, ``cos_theta`` ``(B, M)``
        and ``score`` ``(B, M)``.
    points : N, the cloud size the network takes.
    seed : ``base.seed``; the resampling stream derives from it.
    refinement : the physics check of the candidates (module docstring); None, or ``refine``
        off: the network's own order.
    source : what errors of the network's name (its model file, once loaded).
    """

    net: torch.nn.Module
    points: int = DEFAULT_POINTS
    seed: int = 0
    refinement: RefinementConfig | None = None
    source: str | Path = "the network"

    def __post_init__(self) -> None:
        self.net.eval()

    def with_refinement(self, **changes) -> "Predictor":
        """The same network with its physics check changed (``RefinementConfig`` fields)."""
        return dataclasses.replace(self, refinement=dataclasses.replace(
            self.refinement or RefinementConfig(), **changes))

    @classmethod
    def load(cls, path: str | Path | None = None, seed: int | None = None,
             params: dict | None = None) -> "Predictor":
        """Load ``path`` (default: :data:`DEFAULT_MODEL`) and its ``l2g.json`` beside it.

        A missing, corrupt or mismatched file is an :class:`InputError` naming it. ``params``
        (default: this checkout's ``params.yaml``) gives the physics check (``predict``,
        ``label``, ``generate.density``) and, unless ``seed`` is given, ``base.seed``.
        """
        path = Path(path) if path is not None else DEFAULT_MODEL
        if not (path.exists() or path.is_symlink()):
            hint = " (train one with `dvc repro train`, or pass --model)" if path == DEFAULT_MODEL else ""
            raise InputError(path, f"no such model file{hint}")
        if path.is_dir():
            raise InputError(path, "is not a file: a model is the .pt file `train` writes")
        regular_file(path)  # a dangling link or a loop of links, a device, a pipe: one line
        meta_file = metadata_path(path)
        if not (meta_file.exists() or meta_file.is_symlink()):
            raise InputError(meta_file, f"no such file: a model ({path.name} here) needs its "
                                        "settings beside it (`train` writes both)")
        net, meta = load_l2g(path, meta_file)
        params = load_params() if params is None else params
        seed = int(params["base"]["seed"]) if seed is None else seed
        return cls(net=net, points=meta["points"], seed=seed,
                   refinement=RefinementConfig.from_params(params), source=path)

    def predict(self, points: np.ndarray, top: int | None = 5, refine: bool | None = None
                ) -> list[Grasp]:
        """Grasps for a cloud, best first.

        points : (n, 3) float, metres, any frame, in any order; any n >= 1 (its distinct points
            resampled to N; the physics check needs a cloud with a 3-D convex hull).
        top : how many grasps at most; None for every distinct candidate.
        refine : check the candidates by S (default: the refinement config's ``refine``).
        Returns at most ``top`` grasps in the input's frame and units.
        """
        cloud = validate_cloud(points)
        cloud = cloud[canonical_rows(cloud)]
        rows = resample(len(cloud), count=self.points, rng=rng(self.seed, *RESAMPLE_STREAM))
        normalised, centre, scale = normalise(cloud[rows])
        normalised = np.ascontiguousarray(normalised, dtype=np.float32)
        with torch.inference_mode(), flushed_denormals(), inference_kernels():
            out = self.net(torch.from_numpy(normalised)[None])
        c1_rows = rows[out["c1_index"][0].numpy()]
        c2, cos_theta, score = (out[k][0].double().numpy() for k in ("c2", "cos_theta", "score"))
        if not all(np.isfinite(a).all() for a in (c2, cos_theta, score)):
            raise InputError(self.source, "the network's outputs are NaN or infinite on this "
                                          "cloud (weights out of range, e.g. a negative variance?)")
        theta = np.arccos(np.clip(cos_theta, -1.0, 1.0))
        c2_world = np.asarray(denormalise(c2, centre, scale), dtype=np.float64)
        if refine is None:
            refine = self.refinement is not None and self.refinement.refine
        if refine:
            # Each point of the sample once: a cloud smaller than N reaches the network padded
            # with repeats, and a repeated point would fill its own neighbourhood's plane fit.
            seen = np.unique(rows)
            sample = cloud[seen]
            pairs = check_candidates(sample, np.searchsorted(seen, c1_rows), c2_world, score,
                                     self.refinement or RefinementConfig())
            grasps = [Grasp(c1=sample[p.i], c2=sample[p.j], theta=float(theta[p.origin]),
                            score=float(score[p.origin]), stability=p.S) for p in pairs]
            return grasps if top is None else grasps[:top]
        order = np.argsort(-score, kind="stable")
        _, first = np.unique(c1_rows[order], return_index=True)
        keep = order[np.sort(first)]
        c1_world = cloud[c1_rows[keep]]
        grasps = [Grasp(c1=a, c2=b, theta=float(t), score=float(s))
                  for a, b, t, s in zip(c1_world, c2_world[keep], theta[keep], score[keep])
                  if np.linalg.norm(a - b) > DEGENERATE]
        return grasps if top is None else grasps[:top]


@contextlib.contextmanager
def flushed_denormals() -> Iterator[None]:
    """Flush subnormal floats to zero inside the block only.

    Trained weights drive some activations subnormal, which the CPU computes several times
    slower (about 170 ms against 62 ms a cloud, the same grasps); the flag is
    process-wide (FTZ/DAZ) and other numerical code (scipy's KD-tree among them) must not run
    under it, so it is restored to torch's default on the way out.
    """
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


@contextlib.contextmanager
def one_core() -> Iterator[None]:
    """Run the predictor on one core inside the block, as its latency figure is stated: torch on
    one thread, and numpy's and scipy's BLAS and OpenMP pools too (``threadpoolctl``; with a second
    BLAS thread the check waits on whichever core is busy: 88 ms against 66 ms a cloud while
    another process holds the other core)."""
    from threadpoolctl import threadpool_limits

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with threadpool_limits(limits=1):
            yield
    finally:
        torch.set_num_threads(before)


def validate_cloud(points: np.ndarray) -> np.ndarray:
    """``points`` as ``(n, 3)`` float64, or an :class:`InputError` saying what is wrong."""
    cloud = np.asarray(points, dtype=np.float64)
    if cloud.ndim != 2 or cloud.shape[1] != 3:
        raise InputError(None, f"a cloud must be an (n, 3) array, not {cloud.shape}")
    if len(cloud) == 0:
        raise InputError(None, "the cloud is empty")
    if not np.isfinite(cloud).all():
        raise InputError(None, "the cloud holds NaN or infinite coordinates")
    if np.ptp(cloud, axis=0).max() <= DEGENERATE:
        raise InputError(None, "the cloud's points all coincide")
    return cloud
