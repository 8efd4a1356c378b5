"""Saving and loading the network's weights: atomic, byte-stable, and never unpickling.

``models/l2g.pt`` holds the L2G ``state_dict`` and ``models/l2g.json`` its constructor arguments;
``models/deco_pretrained.pt`` the pretext-trained encoder branches (no fusion layers).
"""

from __future__ import annotations

import inspect
import io
import pickle
import warnings
from pathlib import Path
from typing import Any

import torch

from stablegrasp.errors import InputError
from stablegrasp.model.l2g import L2G
from stablegrasp.params import integer
from stablegrasp.storage import atomic_path, load_json, regular_file


def save_state(state: dict[str, torch.Tensor], path: str | Path) -> None:
    """``torch.save`` a state dict atomically, with bytes that do not depend on ``path``."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    with atomic_path(path, ".pt") as tmp:
        tmp.write_bytes(buffer.getvalue())


def load_state(path: str | Path) -> dict[str, torch.Tensor]:
    """A state dict read with ``weights_only=True`` (never unpickling code); any failure is an
    :class:`InputError` naming ``path``."""
    regular_file(path)
    try:
        with warnings.catch_warnings():  # torch's on a bare pickle, refused below in one line
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            state = torch.load(path, weights_only=True, map_location="cpu")
    except pickle.UnpicklingError:  # torch's own text advises unpickling it anyway: not here
        raise InputError(path, "not a PyTorch state_dict: a pickle of something other than "
                               "tensors, or not a PyTorch file at all (never unpickled)") from None
    except Exception as exc:  # torch raises many types for a corrupt or foreign file
        problem = " ".join(str(exc).split()).split(". ")[0][:200] or type(exc).__name__
        raise InputError(path, f"not a readable PyTorch state_dict ({problem})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise InputError(path, "not a state_dict: expected a mapping of names to tensors")
    broken = [name for name, v in state.items() if v.is_floating_point() and not v.isfinite().all()]
    if broken:
        raise InputError(path, f"{len(broken)} tensors hold NaN or infinite weights (first: "
                               f"{broken[0]})")
    return state


def build_l2g(config: Any, source: str | Path, what: str, points: int | None = None) -> L2G:
    """``L2G(**config)`` for clouds of ``points`` points; a config it cannot take, that lacks
    one of its arguments, or that needs more points, is an InputError naming ``source``:
    ``what`` (e.g. "train.model") and the network's own complaint.

    Every argument must be there: the network is what the config says, never ``L2G``'s
    defaults. A default taken in silence could build another network than the one meant (a
    graph's ``global_k``, say), with weights of the same shapes, so no load would notice."""
    if not isinstance(config, dict):
        raise InputError(source, f"{what} must be a mapping of L2G's arguments, got {config!r}")
    missing = [name for name in inspect.signature(L2G).parameters if name not in config]
    if missing:
        raise InputError(source, f"{', '.join(f'{what}.{name}' for name in missing)} "
                                 f"{'is' if len(missing) == 1 else 'are'} missing (the network is "
                                 f"built from {what} alone, not from L2G's defaults)")
    try:
        net = L2G(**config)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise InputError(source, f"{what} is not a valid network config: "
                                 f"{str(exc).splitlines()[0]}") from None
    if points is not None and points < net.fewest_points:
        raise InputError(source, f"{what} needs clouds of at least {net.fewest_points} points "
                                 f"(its neighbour counts); these have {points}")
    return net


def check_l2g_config(config: Any, source: str | Path, what: str) -> None:
    """:func:`build_l2g`'s checks of ``config`` alone, before a stage reads its data (a minute
    in ``train``), leaving torch's random stream as it was (building the network draws from
    it)."""
    with torch.random.fork_rng(devices=[]):
        build_l2g(config, source, what)


def load_l2g(weights: str | Path, meta: str | Path) -> tuple[L2G, dict[str, Any]]:
    """The trained network in eval mode and its ``l2g.json`` (``config``, ``points``, ``params``);
    a missing, corrupt or mismatched file is an :class:`InputError` naming it."""
    info = load_json(meta)
    if not isinstance(info, dict) or not isinstance(info.get("config"), dict):
        raise InputError(meta, "expected a JSON object with a 'config' object")
    points = info.get("points")
    if not (integer(points) and points >= 1):
        raise InputError(meta, f"'points' must be a positive integer, not {points!r}")
    net = build_l2g(info["config"], meta, "config", points)
    try:
        net.load_state_dict(load_state(weights))
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        raise InputError(weights, f"does not match the network of {Path(meta).name}: "
                                  f"{' '.join(first[1:3]) or first[0]}") from None
    return net.eval(), info


def encoder_branches(net: L2G) -> dict[str, torch.Tensor]:
    """The encoder's pretext-trained part (both branches, not the fusion) as a state dict."""
    return {k: v for k, v in net.encoder.state_dict().items() if not k.startswith("fuse_")}


def load_pretrained_encoder(net: L2G, path: str | Path) -> None:
    """Load ``models/deco_pretrained.pt`` into ``net.encoder`` (the fusion stays as it is)."""
    state = load_state(path)
    if set(state) != set(encoder_branches(net)):
        raise InputError(path, "weights do not fit train.model (pretrained with another config?)")
    try:
        net.encoder.load_state_dict(state, strict=False)
    except RuntimeError as exc:
        raise InputError(path, f"weights do not fit train.model: {str(exc).splitlines()[0]}") from None
