"""Saving and loading the network's weights: atomic, byte-stable, and never unpickling.

``models/l2g.pt`` holds the L2G ``state_dict`` and ``models/l2g.json`` its constructor arguments;
``models/deco_pretrained.pt`` the pretext-trained encoder branches (no fusion layers).
"""

from __future__ import annotations

import inspect
import io
import pickle
import warnings
import zipfile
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


#: The most weights a network config may ask for (4 GB of float32; the default has 1.6 million).
MOST_WEIGHTS = 1_000_000_000
#: The most layers a config's width lists and block counts may ask for (the default's have 2 to
#: 4): each is a module to build, even on the meta device (10^4 blocks took half a minute).
MOST_LAYERS = 64
#: The most points a model's ``l2g.json`` may ask clouds to be resampled to (the network's
#: memory grows with them: about 4 GB at this count; the pipeline trains on 2 000).
MOST_POINTS = 1_000_000


def _unpacked_size(path: str | Path, most: int) -> None:
    """Refuse a zip archive (``torch.save``'s format) whose entries unpack to more than
    ``most`` bytes: a compressed one of 1 MB can ask ``torch.load`` for gigabytes."""
    if not zipfile.is_zipfile(path):
        return
    try:
        with zipfile.ZipFile(path) as archive:
            unpacked = sum(entry.file_size for entry in archive.infolist())
    except (zipfile.BadZipFile, OSError, ValueError):
        return  # torch.load says what is wrong with it
    if unpacked > most:
        raise InputError(path, f"its entries unpack to {unpacked:,} bytes, more than the "
                               f"{most:,} its network's weights take in float64")


def _most_bytes(module: torch.nn.Module) -> int:
    """The bytes a state dict of ``module`` may unpack to: every value in float64, and 1 MB for
    the archive's own records."""
    return 8 * sum(v.numel() for v in module.state_dict().values()) + (1 << 20)


def _unusual(tensor: torch.Tensor) -> str | None:
    """What makes ``tensor`` no plain, real, dense tensor of values (None: nothing)."""
    if tensor.is_meta:
        return "a meta tensor (a shape without values)"
    if tensor.is_quantized:
        return "quantized"
    if tensor.layout != torch.strided:
        return f"not dense ({tensor.layout})"
    if tensor.is_complex():
        return f"complex ({tensor.dtype})"
    return None


def load_state(path: str | Path, most: int | None = None) -> dict[str, torch.Tensor]:
    """A state dict of plain real tensors by name, read with ``weights_only=True`` (never
    unpickling code), from an archive that unpacks to at most ``most`` bytes where given; any
    failure is an :class:`InputError` naming ``path``."""
    regular_file(path)
    if most is not None:
        _unpacked_size(path, most)
    try:
        with warnings.catch_warnings():  # torch's (a bare pickle, quantized tensors): the
            warnings.simplefilter("ignore")  # file is refused below in one line, or accepted
            state = torch.load(path, weights_only=True, map_location="cpu")
    except pickle.UnpicklingError:  # torch's own text advises unpickling it anyway: not here
        raise InputError(path, "not a PyTorch state_dict: a pickle of something other than "
                               "tensors, or not a PyTorch file at all (never unpickled)") from None
    except Exception as exc:  # torch raises many types for a corrupt or foreign file
        problem = " ".join(str(exc).split()).split(". ")[0][:200] or type(exc).__name__
        raise InputError(path, f"not a readable PyTorch state_dict ({problem})") from None
    if not isinstance(state, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                              for k, v in state.items()):
        raise InputError(path, "not a state_dict: expected a mapping of names to tensors")
    for name, v in state.items():
        if problem := _unusual(v):
            raise InputError(path, f"{name} is {problem}: a state_dict holds plain real tensors")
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
    deep = [name for name, value in config.items()
            if (isinstance(value, (list, tuple)) and len(value) > MOST_LAYERS)
            or (name.endswith("_blocks") and integer(value) and value > MOST_LAYERS)]
    if deep:
        raise InputError(source, f"{what}.{deep[0]} asks for more than {MOST_LAYERS} layers: a "
                                 "size is wrong")
    # First without values (the meta device allocates nothing, and the CPU's random stream
    # stays as it was), so that a size of 10^9 is refused before it asks for gigabytes.
    with torch.random.fork_rng(devices=[]), torch.device("meta"):
        shape = _l2g(config, source, what)
    if points is not None and points < shape.fewest_points:
        raise InputError(source, f"{what} needs clouds of at least {shape.fewest_points} points "
                                 f"(its neighbour counts); these have {points}")
    size = sum(p.numel() for p in shape.parameters())
    if size > MOST_WEIGHTS:
        raise InputError(source, f"{what} makes a network of {size:.3g} weights, over "
                                 f"{MOST_WEIGHTS:.0e} (4 GB of float32): a size is wrong")
    return _l2g(config, source, what)


def _l2g(config: dict, source: str | Path, what: str) -> L2G:
    """``L2G(**config)``, its complaint an InputError naming ``source``."""
    try:
        return L2G(**config)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise InputError(source, f"{what} is not a valid network config: "
                                 f"{str(exc).splitlines()[0]}") from None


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
    if not (integer(points) and 1 <= points <= MOST_POINTS):
        raise InputError(meta, f"'points' must be an integer from 1 to {MOST_POINTS:,}, "
                               f"not {points!r}")
    net = build_l2g(info["config"], meta, "config", points)
    state = load_state(weights, _most_bytes(net))
    mismatch = _mismatch(state, net)
    if mismatch:
        raise InputError(weights, f"does not match the network of {Path(meta).name}: {mismatch}")
    try:
        net.load_state_dict(state)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        raise InputError(weights, f"does not match the network of {Path(meta).name}: "
                                  f"{' '.join(first[1:3]) or first[0]}") from None
    return net.eval(), info


def _mismatch(state: dict[str, torch.Tensor], net: L2G) -> str | None:
    """How the tensors of ``state`` differ from ``net``'s by name, shape or kind (None: they do
    not): where the network has floats, any real float (cast on loading). BatchNorm's counters
    (``num_batches_tracked``, unread in eval mode) may be of any real kind or missing, as
    BatchNorm takes them."""
    own = net.state_dict()
    missing = [k for k in own if k not in state and not k.endswith(".num_batches_tracked")]
    unexpected = [k for k in state if k not in own]
    if missing or unexpected:
        counts = [f"{len(names)} tensor{'s' * (len(names) != 1)} {what} (first: {names[0]})"
                  for names, what in ((missing, "missing"), (unexpected, "unexpected")) if names]
        encoder = " (the pretrained encoder's, deco_pretrained.pt?)" \
            if state and set(state) == set(encoder_branches(net)) else ""
        return ", ".join(counts) + encoder
    for name, theirs in state.items():
        mine = own[name]
        if theirs.shape != mine.shape:
            return f"{name} has shape {tuple(theirs.shape)}, the network's {tuple(mine.shape)}"
        if mine.is_floating_point() and not theirs.is_floating_point():
            return f"{name} is {theirs.dtype}, the network's {mine.dtype}"
    return None


def encoder_branches(net: L2G) -> dict[str, torch.Tensor]:
    """The encoder's pretext-trained part (both branches, not the fusion) as a state dict."""
    return {k: v for k, v in net.encoder.state_dict().items() if not k.startswith("fuse_")}


def load_pretrained_encoder(net: L2G, path: str | Path) -> None:
    """Load ``models/deco_pretrained.pt`` into ``net.encoder`` (the fusion stays as it is)."""
    state = load_state(path, _most_bytes(net.encoder))
    if set(state) != set(encoder_branches(net)):
        raise InputError(path, "weights do not fit train.model (pretrained with another config?)")
    try:
        net.encoder.load_state_dict(state, strict=False)
    except RuntimeError as exc:
        raise InputError(path, f"weights do not fit train.model: {str(exc).splitlines()[0]}") from None
