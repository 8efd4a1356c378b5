"""Reading ``params.yaml`` and deriving every random stream from ``base.seed``.

Every random choice in the pipeline goes through :func:`rng`, keyed by names (stage, object id,
purpose), so that one object's draws do not depend on how many objects came before it, on the
order of parallel work, or on which stage asks.
"""

from __future__ import annotations

import math
import zlib
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, NamedTuple

import numpy as np
import yaml

from stablegrasp.errors import InputError


#: The project's parameter file, relative to the checkout (:func:`find_root`); every error names
#: it so.
PARAMS_NAME = "params.yaml"


def find_root() -> Path:
    """The checkout this process works in: the nearest folder at or above the working directory
    that holds both ``dvc.yaml`` and ``params.yaml``, else the one the package lives in.

    DVC runs an experiment's stages in a temporary copy of the workspace (``dvc exp run
    --temp``, the queue), so the stages must read and write that copy, not the package's.
    """
    here = Path.cwd()
    for folder in (here, *here.parents):
        if (folder / "dvc.yaml").is_file() and (folder / PARAMS_NAME).is_file():
            return folder
    return Path(__file__).resolve().parents[2]


REPO_ROOT = find_root()
PARAMS_FILE = REPO_ROOT / PARAMS_NAME


class Rule(NamedTuple):
    """What one value of ``params.yaml`` must be.

    kind : "count" (an integer; an ``n_jobs`` may also be joblib's -1), "number" (anything
    ``float`` reads, finite; or one of ``choices``, where it has them), "pair" (two such
    numbers), "range" (two such numbers, low <= high, or low < high if ``strict``), "flag" (true
    or false), "text" (a non-empty string), "optional text" (a string or nothing: empty or absent
    means none) or "choice" (one of ``choices``). least, most : the bounds of a count, a number
    or both numbers of a pair or range, inclusive unless ``above`` / ``below``.
    """

    kind: str
    least: float | None = None
    most: float | None = None
    above: bool = False
    below: bool = False
    choices: tuple[str, ...] = ()
    strict: bool = False


def _count(least: int, most: int | None = None) -> Rule:
    return Rule("count", least, most)


def _number(least: float, most: float | None = None, above: bool = False,
            below: bool = False) -> Rule:
    return Rule("number", least, most, above, below)


#: How far (micrometres) a repeated bisection moves each contact (``simulate.jitter_um``,
#: ``critical-mass --jitter-um``) by default, and at most: 1 mm is already a move a hand makes.
JITTER_UM, MAX_JITTER_UM = 1.0, 1000.0

#: The most directions Eq. 1's mean may be estimated over (``label.n_directions``): 2^20, whose
#: set takes 48 MiB and with which ``stablegrasp label`` takes about a minute for one cloud of 50
#: keypoints (seconds at the default 2000). At 2^30 the set alone would take 48 GiB.
MAX_DIRECTIONS = 1 << 20

#: The widest and tallest simulated depth image (``generate.cameras``), in pixels: wider than any
#: depth camera's sensor. A size it cannot allocate stops a generate worker with a C++ error,
#: not Python's MemoryError.
MAX_IMAGE_SIDE = 4096
#: The most cameras of the ring (``generate.cameras.count``), one every 5.6 degrees, and the most
#: pixels of all their images together: four of the widest. Every image is rendered and
#: stitched, so a worker's memory grows with their sum: one image of 4096 x 4096 took it to
#: 2.0 GB, four to 6.9 GB (measured in session 45; at the defaults' 4 x 240 x 180, far less).
MAX_CAMERAS, MAX_PIXELS = 64, 4 * MAX_IMAGE_SIDE ** 2

#: The finest meshes ``generate.mesh`` may ask for, about a million faces each: an icosphere of 8
#: subdivisions (1.3 million faces) and 1024 ``sections`` (a cylinder's facets 0.25 mm wide at
#: the largest radius, against voxels of 1 mm; the two hemispheres about a million faces, built
#: in 1 s; at 2048 sections 4.2 million, 11 s and 2.5 GB).
MAX_SUBDIVISIONS, MAX_SECTIONS = 8, 1024
#: The smallest ``generate.sizes.two_hemispheres.radius_ratio``: a small dome under a hundredth
#: of the large one (0.4 mm at the largest default radius) is finer than the voxels, and under
#: about 1e-8 its mesh leaks (``shapes._revolved``).
MIN_RADIUS_RATIO = 0.01

#: The most horizontal lines through the centre of mass ``predict`` closes on (one every 0.05
#: degrees of the half turn) and tangent moves a contact tries a step (one a degree): more would
#: only repeat the candidates (at 10^20 numpy cannot make the angles).
MAX_CENTROID_LINES, MAX_SEARCH_MOVES = 3600, 360

#: The shortest torque length (m) the stability model takes: ``label.torque_length`` as a number,
#: and a radius given to ``stablegrasp.mechanics``, are refused below it, and a grasp span or
#: object radius below it counts as contacts that coincide (S = 0). A micrometre is far below
#: any grasp's; near 1e-308 the moments' scale overflows.
MIN_TORQUE_LENGTH = 1e-6

#: The most workers or threads a stage may start (``*.n_jobs``, ``train.threads``,
#: ``train.num_workers``): more than one machine's cores. joblib and torch would try to start
#: them all (at 10^20 torch's own overflow error, after the stages before ``train`` had run).
MAX_WORKERS = 1024

_FLAG, _TEXT = Rule("flag"), Rule("text")
_POSITIVE, _AT_LEAST_0, _FRACTION = _number(0, above=True), _number(0), _number(0, 1)

#: L2G's four losses, which ``model.module.L2GModule`` sums by ``train.loss_weights``.
LOSSES = ("simplification", "projection", "prediction", "classification")
#: The values of ``params.yaml`` that :func:`load_params` checks before any stage starts work, by
#: dotted key (``*``: any name at that level), with those of :func:`choice_rules`. Absent keys are
#: the stages' to default. The ``simulate`` rules are also the ones ``sim.scene.SimConfig`` checks
#: when it is built and ``sim.experiments.stage_counts`` when it reads the stage's counts; the
#: ``label`` rules of the stability model's fields are the ones ``mechanics.StabilityConfig``
#: checks.
#: ``train.model`` is checked by the network it builds (``model.weights.build_l2g``).
RULES: dict[str, Rule] = {
    "base.seed": _count(0),
    "generate.objects_per_shape": _count(1),
    "generate.points": _count(1),
    "generate.density": _POSITIVE,
    "generate.n_jobs": _count(1, MAX_WORKERS),
    "generate.sizes.*.*": Rule("range", 0, above=True),
    "generate.sizes.two_hemispheres.radius_ratio": Rule("range", MIN_RADIUS_RATIO, 1),
    "generate.mesh.sphere_subdivisions": _count(1, MAX_SUBDIVISIONS),
    "generate.mesh.sections": _count(3, MAX_SECTIONS),
    "generate.cameras.count": _count(1, MAX_CAMERAS),
    "generate.cameras.width": _count(1, MAX_IMAGE_SIDE),
    "generate.cameras.height": _count(1, MAX_IMAGE_SIDE),
    "generate.cameras.fov_deg": _number(0, 180, above=True, below=True),
    "generate.cameras.distance": _POSITIVE,
    "generate.cameras.elevation_deg": _number(0, 90, above=True, below=True),
    "generate.noise.base": _AT_LEAST_0,
    "generate.noise.quadratic": _AT_LEAST_0,
    "generate.table_clearance": _AT_LEAST_0,
    "generate.voxel_size": _POSITIVE,
    "generate.normal_neighbours": _count(3),
    "keypoints.count": _count(2),
    "keypoints.normal_weight": _AT_LEAST_0,
    # The stability model of Eq. 1-3. Below alpha = 1 the contact set of Eq. 2 has no closed
    # convex hull here; the torque length is metres or the name of a length of the object.
    **{f"label.{name}": _POSITIVE for name in ("mu", "torsion_k", "n_max", "f_ref", "g")},
    "label.torsion_alpha": _number(1),
    "label.torque_length": Rule("number", MIN_TORQUE_LENGTH,
                                choices=("object_radius", "grasp_span")),
    "label.gravity": _FLAG,
    "label.n_directions": _count(16, MAX_DIRECTIONS),
    "label.n_jobs": _count(1, MAX_WORKERS),
    "label.backend": Rule("choice", choices=("loky", "dask")),
    "label.scheduler": Rule("optional text"),  # empty (or blank): a local cluster
    "pretrain.epochs": _count(1),
    "pretrain.batch_size": _count(2),
    "pretrain.lr": _POSITIVE,
    "pretrain.noise_sigma": _AT_LEAST_0,
    "pretrain.temperature": _POSITIVE,
    "pretrain.crop": _number(0, 1, below=True),
    "pretrain.scale": Rule("range", 0, above=True),
    "pretrain.max_objects": _count(0),
    "train.pretrained": _FLAG,
    "train.split.*": _FRACTION,
    "train.positive_ratio": _number(0, 1, above=True),
    "train.negative_ratio": _FRACTION,
    "train.negatives": _count(1),
    "train.contact_radius": _POSITIVE,
    "train.classifier_grasps": _count(2),
    "train.augment.rotate_z": _FLAG,
    "train.augment.jitter": _AT_LEAST_0,
    "train.batch_size": _count(1),
    "train.lr": _POSITIVE,
    "train.weight_decay": _AT_LEAST_0,
    "train.lr_step_epochs": _count(1),
    "train.lr_gamma": _number(0, 1, above=True),
    "train.max_epochs": _count(1),
    **{f"train.loss_weights.{name}": _AT_LEAST_0 for name in LOSSES},
    "train.rotation_weight": _AT_LEAST_0,
    "train.match_radius": _AT_LEAST_0,
    "train.threads": _count(0, MAX_WORKERS),
    "train.num_workers": _count(0, MAX_WORKERS),
    "train.num_nodes": _count(1),
    "train.mlflow_uri": _TEXT,
    "train.mlflow_artifacts": _TEXT,
    "train.experiment": _TEXT,
    "train.registered_model": _TEXT,
    "predict.refine": _FLAG,
    "predict.network_candidates": _FLAG,
    "predict.antipodes": _FLAG,
    "predict.edge_tolerance": _AT_LEAST_0,
    "predict.centroid_lines": _count(0, MAX_CENTROID_LINES),
    "predict.ray_radius": _POSITIVE,
    "predict.pad_depth": _AT_LEAST_0,
    "predict.check_pairs": _count(0),
    "predict.coarse_directions": _count(1),
    "predict.normal_neighbours": _count(3),
    "predict.search_pairs": _count(0),
    "predict.search_steps": _count(0),
    "predict.search_step": _POSITIVE,
    "predict.search_moves": _count(1, MAX_SEARCH_MOVES),
    "predict.final_pairs": _count(1),
    "predict.final_directions": _count(1),
    "predict.max_width": _POSITIVE,
    "evaluate.top": _count(1),
    "evaluate.success_threshold": _FRACTION,
    "evaluate.reference_pairs": _count(1),
    "evaluate.rule_distance": _POSITIVE,
    "evaluate.rule_angle_deg": _number(0, 180, above=True),
    "simulate.objects_per_shape": _count(1),
    "simulate.validity_grasps": _count(1),
    "simulate.validity_objects": _count(1),
    "simulate.zero_grasps": _count(0),
    "simulate.literal_measure": _FLAG,
    "simulate.approach_angles": _count(1),
    "simulate.mass_bounds": Rule("range", 0, strict=True),
    "simulate.tolerance": _POSITIVE,
    "simulate.repeats": _count(1),
    "simulate.jitter_um": _number(0, MAX_JITTER_UM, above=True),
    "simulate.n_jobs": _count(1, MAX_WORKERS),
    "simulate.time_step": _POSITIVE,
    "simulate.robot_offset": Rule("pair"),
    **{f"simulate.{name}": _POSITIVE for name in (
        "carry_height", "approach_distance", "retreat_step", "approach_time", "close_time",
        "carry_time", "settle_time", "ball_radius", "drop_height")},
    "simulate.max_retreat": _AT_LEAST_0,
    "simulate.incline_deg": _number(0, 90, above=True, below=True),
    "simulate.run_length": _POSITIVE,
    "simulate.ramp_gap": _AT_LEAST_0,
    "simulate.aim_along_axis": Rule("number"),
    "simulate.aim_below": Rule("number"),
    # Where the ball comes from (see ``sim.trial``): the design's side, away from the palm (or
    # the robot), first; "near" is its mirror, for experiments.
    "simulate.knock_side": Rule("choice", choices=("away", "near")),
    **{f"simulate.{name}": _POSITIVE for name in (
        "roll_timeout", "observe_time", "slip_tolerance", "turn_tolerance_deg")},
    "simulate.cone_friction": _FLAG,
    "speed.literal_pairs": _count(1),
}

#: The ``simulate`` stage's own counts (the scene's numbers are ``SimConfig``'s), read as they are
#: (``sim.experiments.stage_counts``); the least each may be is its rule's in ``RULES`` (an
#: ``n_jobs`` may also be joblib's -1).
STAGE_COUNTS = ("objects_per_shape", "validity_grasps", "validity_objects", "zero_grasps",
                "approach_angles", "n_jobs")
#: The keys of ``RULES`` that ``params.yaml`` may leave out, each read with a default where it is
#: used (its config's field: ``StabilityConfig``, ``RefinementConfig``, ``EvaluationConfig``,
#: ``SimConfig``; or the stage's own), but the ``simulate`` counts.
OPTIONAL = ("generate.n_jobs", "label.*", "train.augment.*", "predict.*", "evaluate.*",
            "simulate.*")
#: Keys the stages read as they are that :func:`required_keys` would otherwise leave out: values
#: their own code checks (no rule names them), and the ``simulate`` stage's counts (the rest of
#: ``simulate`` is ``OPTIONAL``).
REQUIRED = ("keypoints.method", "train.accelerator", "train.devices", "train.strategy",
            *(f"simulate.{name}" for name in STAGE_COUNTS))
#: Groups the stages read as they are, which must be mappings of keys (``RULES`` may name only
#: keys inside them, or none).
REQUIRED_GROUPS = ("label", "generate.sizes", "train.model", "train.split", "train.augment",
                   "train.loss_weights")
#: Groups whose keys another check holds: ``train.model`` is L2G's arguments, which
#: ``model.weights.build_l2g`` takes by name and refuses when unknown.
CHECKED_AS_GROUPS = ("train.model",)


class Order(NamedTuple):
    """What goes wrong when two values of ``params.yaml`` (both checked by ``RULES`` first) are
    out of order: ``low`` above ``high``, or at it if ``strict``. A range's ``high`` is its width."""

    problem: str
    strict: bool = False


#: Pairs of values that must come in order, by their dotted keys ``(low, high)``.
ORDERS: dict[tuple[str, str], Order] = {
    ("train.negative_ratio", "train.positive_ratio"):
        Order("a pair would be both a positive and a negative"),
    ("simulate.tolerance", "simulate.mass_bounds"):
        Order("the bisection would take no step: every critical mass one of the bounds",
              strict=True),
    **{("simulate.time_step", f"simulate.{name}"):
       Order(f"{what} would last no step of the simulation") for name, what in (
           ("roll_timeout", "the ball's roll"), ("observe_time", "the watch after the impact"))},
}
#: The splits of each shape's objects (``train.split``'s keys), in the order they are cut.
SPLITS = ("train", "val", "test")


def choice_rules() -> dict[str, Rule]:
    """The values that name a cloud source (``shapes.SOURCES``, imported when the check runs,
    since ``shapes`` is heavy to import; ``keypoints.method`` is its own stage's to check)."""
    from stablegrasp.shapes import SOURCES

    return {"train.cloud_source": Rule("choice", choices=SOURCES),
            "speed.source": Rule("choice", choices=SOURCES)}


def checked_count(key: str, value: Any, least: int, path: str | Path,
                  most: int | None = None) -> int:
    """``value`` if it is an integer at or above ``least`` and at most ``most`` (an ``n_jobs``
    may also be joblib's -1), else an InputError naming ``path`` and the dotted ``key``."""
    jobs = key.rpartition(".")[2] == "n_jobs"
    if integer(value) and ((least <= value and (most is None or value <= most))
                           or (jobs and value == -1)):
        return value
    raise InputError(path, f"{key} must be an integer >= {least}"
                           f"{f' and <= {most}' if most is not None else ''}"
                           f"{' (or -1: every core)' if jobs else ''}, got {value!r}")


def yaml_number(value: Any) -> Any:
    """A float from an int or from text that spells a number (YAML 1.1 reads ``1e-3``, with no
    dot, as a string); anything else, a bool too, unchanged for the caller's own check."""
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float, str)):
        try:
            return float(value)
        except ValueError:  # text that is no number
            pass
        except OverflowError:  # an int past float's range (10**400): refused as infinite
            return math.inf
    return value


def integer(value: Any) -> bool:
    """``value`` is an int (not a bool)."""
    return isinstance(value, int) and not isinstance(value, bool)


def number(value: Any) -> bool:
    """``value`` is an int or a float, not a bool: a number as JSON and YAML read it (NaN and
    infinity included)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def finite_number(value: Any) -> bool:
    """``value`` is a finite int or float (not a bool); an int past float's range is not."""
    try:
        return number(value) and math.isfinite(value)
    except OverflowError:
        return False


def _in_bounds(value: Any, rule: Rule) -> bool:
    """``value`` is a finite number within the rule's bounds."""
    return finite_number(value) and (
        rule.least is None or (value > rule.least if rule.above else value >= rule.least)) and (
        rule.most is None or (value < rule.most if rule.below else value <= rule.most))


def _bounds(rule: Rule) -> str:
    """The rule's bounds in words, e.g. "> 0" or "> 0 and < 180"."""
    low = f"{'>' if rule.above else '>='} {rule.least:g}" if rule.least is not None else ""
    high = f"{'<' if rule.below else '<='} {rule.most:g}" if rule.most is not None else ""
    return " and ".join(part for part in (low, high) if part)


def check_value(key: str, value: Any, rule: Rule, path: str | Path) -> None:
    """An InputError naming ``path`` and the dotted ``key`` unless ``value`` keeps ``rule``."""
    if rule.kind == "count":
        checked_count(key, value, int(rule.least or 0), path,
                      None if rule.most is None else int(rule.most))
        return
    bounds = _bounds(rule)
    if rule.kind == "number":
        ok = _in_bounds(yaml_number(value), rule) or (isinstance(value, str)
                                                      and value in rule.choices)
        wanted = f"a number {bounds}".rstrip() + (
            f" or one of {', '.join(rule.choices)}" if rule.choices else "")
    elif rule.kind in ("pair", "range"):
        pair = [yaml_number(v) for v in value] if isinstance(value, (list, tuple)) else []
        ok = len(pair) == 2 and all(_in_bounds(v, rule) for v in pair)
        wanted = f"two numbers {bounds}".rstrip()
        if rule.kind == "range":
            ok = ok and (pair[0] < pair[1] if rule.strict else pair[0] <= pair[1])
            wanted = f"two numbers [low, high], low {'<' if rule.strict else '<='} high" + (
                f", {bounds}" if bounds else "")
    elif rule.kind == "flag":
        ok, wanted = isinstance(value, bool), "true or false"
    elif rule.kind == "text":
        ok, wanted = isinstance(value, str) and bool(value.strip()), "a non-empty string"
    elif rule.kind == "optional text":
        ok, wanted = value is None or isinstance(value, str), "a string (empty: none)"
    else:
        ok, wanted = value in rule.choices, f"one of {', '.join(rule.choices)}"
    if not ok:
        raise InputError(path, f"{key} must be {wanted}, got {value!r}")


def checked_field(key: str, value: Any) -> Any:
    """``value`` checked by its rule ``RULES[key]`` (an InputError naming params.yaml), as a
    config holds it: a number as a float (YAML 1.1 reads ``1e-3`` as text), a pair or range as
    a tuple of floats, anything else as it is (``SimConfig``, ``StabilityConfig``)."""
    rule = RULES[key]
    check_value(key, value, rule, PARAMS_NAME)
    if rule.kind == "number":
        return yaml_number(value)
    return tuple(map(yaml_number, value)) if rule.kind in ("pair", "range") else value


def slots_at(params: Any, parts: list[str], prefix: str = ""
             ) -> Iterator[tuple[str, dict, Any]]:
    """(dotted key, its group, its key there) of every value of ``params`` at the path ``parts``
    (at least one; ``*``: any key), so that a caller can replace it whatever its key is."""
    if isinstance(params, dict):
        for key in (params if parts[0] == "*" else [parts[0]]):
            if key in params:
                dotted = f"{prefix}.{key}" if prefix else key
                if len(parts) == 1:
                    yield dotted, params, key
                else:
                    yield from slots_at(params[key], parts[1:], dotted)


def values_at(params: Any, parts: list[str]) -> Iterator[tuple[str, Any]]:
    """(dotted key, value) of every value of ``params`` at the path ``parts`` (``*``: any key)."""
    for dotted, group, key in slots_at(params, parts):
        yield dotted, group[key]


def required_keys() -> list[str]:
    """The dotted keys ``params.yaml`` must hold: the plain keys of ``RULES`` and
    :func:`choice_rules` (not those with a ``*``) but the ``OPTIONAL`` ones, and ``REQUIRED``."""
    from fnmatch import fnmatchcase

    plain = [key for key in (*RULES, *choice_rules()) if "*" not in key
             and not any(fnmatchcase(key, pattern) for pattern in OPTIONAL)]
    return [*plain, *(key for key in REQUIRED if key not in plain)]


def missing_words(key: str, reads: str = "") -> str:
    """The words for a key of params.yaml that is missing, e.g. "label.mu is missing (the
    pipeline reads it)"; ``reads`` adds what the pipeline reads it for (": ...")."""
    return f"{key} is missing (the pipeline reads it{reads})"


def not_group_words(key: str, value: object, example: str = "") -> str:
    """The words for a key of params.yaml whose ``value`` should be a group of keys, e.g.
    "train must be a group of keys (such as train.lr), got 5" (``base:`` with nothing under it
    is null)."""
    shown = "null" if value is None else repr(value)
    return f"{key} must be a group of keys{f' (such as {example})' if example else ''}, got {shown}"


def _known_patterns() -> list[str]:
    """The dotted keys (``*``: any name at that level) that ``params.yaml`` may hold."""
    return [*RULES, *choice_rules(), *REQUIRED, *CHECKED_AS_GROUPS]


def check_known(params: dict[str, Any], path: str | Path, prefix: tuple[str, ...] = (),
                patterns: list[str] | None = None) -> None:
    """An InputError naming ``path`` for the first key of ``params`` (in the file's order, below
    the names ``prefix``) that the pipeline does not read: one that is none of
    :func:`_known_patterns` nor a group holding one (:func:`unknown_words`), one whose name holds
    a dot (YAML nests groups: ``label: {mu: ...}``, not ``label.mu: ...``), or a group that is
    no mapping of keys (:func:`not_group_words`; null is a group left out, which
    :func:`check_present` names where it must be there). A misspelt optional key had been read
    with its default, and the value written ignored; an empty group holds no value to ignore."""
    from fnmatch import fnmatchcase

    patterns = _known_patterns() if patterns is None else patterns
    for name, value in params.items():
        names = (*prefix, str(name))
        key = ".".join(names)
        if "." in str(name):
            first, _, rest = str(name).partition(".")
            raise InputError(path, f"the key {name!r}{f' in {_shown(prefix)}' if prefix else ''} "
                                   f"has a dot in its name, which no stage reads: nest its group "
                                   f"({first}: and {rest}: under it)")
        if value == {} or any(fnmatchcase(key, pattern) for pattern in patterns):
            continue
        inside = [pattern for pattern in patterns if pattern.count(".") >= len(prefix) + 1
                  and fnmatchcase(key, ".".join(pattern.split(".")[:len(names)]))]
        if not inside:
            raise InputError(path, unknown_words(_shown(names), _guess(names, value)))
        if isinstance(value, dict):
            check_known(value, path, names, inside)
        elif value is not None:
            example = next((pattern for pattern in inside if "*" not in pattern), "")
            raise InputError(path, not_group_words(key, value, example))


def _shown(names: tuple[str, ...]) -> str:
    """The dotted key of ``names``, a name that is blank or padded with spaces quoted."""
    return ".".join(name if name and name.strip() == name else repr(name) for name in names)


def _guess(names: tuple[str, ...], value: Any) -> str | None:
    """The key a user most likely meant by the unknown key ``names`` holding ``value``: among
    the plain keys (or groups, for a group) beside it, the one whose name its own most resembles
    (:func:`closest_name`); else one of its very name in another group; else none."""
    patterns = [pattern.split(".") for pattern in _known_patterns()]
    if isinstance(value, dict):
        kind = sorted({".".join(parts[:n]) for parts in patterns for n in range(1, len(parts))
                       if "*" not in parts[:n]})
    else:
        kind = sorted(".".join(parts) for parts in patterns if "*" not in parts)
    beside = {key.rpartition(".")[2]: key for key in kind
              if key.rpartition(".")[0] == ".".join(names[:-1])}
    close = closest_name(names[-1], beside)
    if close is not None:
        return beside[close]
    return next((key for key in kind if key.rpartition(".")[2] == names[-1].lower()), None)


def closest_name(name: str, names: Iterable[str]) -> str | None:
    """The one of ``names`` that ``name`` most resembles, case aside (difflib's ratio at least
    0.6), else None."""
    from difflib import get_close_matches

    lowered = {known.lower(): known for known in names}
    close = get_close_matches(name.lower(), list(lowered), n=1, cutoff=0.6)
    return lowered[close[0]] if close else None


def unknown_words(key: str, guess: str | None = None) -> str:
    """The words for a key of params.yaml that the pipeline does not read, with the key it
    likely meant, e.g. "label.muu is not a key the pipeline reads (did you mean label.mu?): its
    value would be ignored"."""
    return (f"{key} is not a key the pipeline reads{f' (did you mean {guess}?)' if guess else ''}"
            ": its value would be ignored")


def check_present(params: dict[str, Any], path: str | Path) -> None:
    """An InputError naming ``path`` for the first of ``REQUIRED_GROUPS`` and
    :func:`required_keys` that ``params`` lacks, or that lies in (or is) a group that is no
    mapping of keys (:func:`missing_words`, :func:`not_group_words`)."""
    for key in (*REQUIRED_GROUPS, *required_keys()):
        group, parts = params, key.split(".")
        for depth, part in enumerate(parts):
            here = ".".join(parts[:depth + 1])
            if part not in group:
                raise InputError(path, missing_words(here))
            group = group[part]
            inner = depth + 1 < len(parts)
            if not isinstance(group, dict) and (inner or key in REQUIRED_GROUPS):
                raise InputError(path, not_group_words(here, group, key if inner else ""))


def check_values(params: dict[str, Any], path: str | Path) -> None:
    """An InputError naming ``path`` for the first key that the pipeline does not read
    (:func:`check_known`), then for the first key of :func:`required_keys` that ``params``
    lacks, then for the first value that breaks its rule in ``RULES`` or :func:`choice_rules`,
    then for the first pair out of ``ORDERS``, then for depth images over ``MAX_PIXELS``."""
    check_known(params, path)
    check_present(params, path)
    for pattern, rule in {**RULES, **choice_rules()}.items():
        for key, value in values_at(params, pattern.split(".")):
            check_value(key, value, rule, path)
    check_orders({found: value for pair in ORDERS for key in pair
                  for found, value in values_at(params, key.split("."))}, path)
    cameras = params["generate"]["cameras"]
    pixels = cameras["count"] * cameras["width"] * cameras["height"]
    if pixels > MAX_PIXELS:
        raise InputError(path, f"generate.cameras asks for {pixels} pixels in all (count x width x "
                               f"height), over {MAX_PIXELS}: four images of {MAX_IMAGE_SIDE} x "
                               f"{MAX_IMAGE_SIDE}, which take a generate worker to about 7 GB")
    objects = params["generate"]["objects_per_shape"]
    empty = [name for name, size in zip(SPLITS, split_sizes(params["train"]["split"], objects, path))
             if size == 0]
    if empty:
        raise InputError(path, f"train.split gives {' and '.join(empty)} no object of a shape at "
                               f"generate.objects_per_shape = {objects} (train needs validation "
                               "objects, evaluate and simulate test objects)")


def check_orders(values: dict[str, Any], path: str | Path) -> None:
    """An InputError naming ``path`` for the first pair of ``ORDERS`` that ``values`` (dotted key
    -> value, each checked by its rule) holds out of order; a pair it lacks a key of is skipped."""
    for (low_key, high_key), order in ORDERS.items():
        if low_key not in values or high_key not in values:
            continue
        low, high = values[low_key], values[high_key]
        span = isinstance(high, (list, tuple))
        top = yaml_number(high[1]) - yaml_number(high[0]) if span else yaml_number(high)
        if yaml_number(low) > top or (order.strict and yaml_number(low) == top):
            than = f"the width of {high_key} ({high!r})" if span else f"{high_key} ({high!r})"
            raise InputError(path, f"{low_key} ({low!r}) must "
                                   f"{'be under' if order.strict else 'not exceed'} {than}: "
                                   f"{order.problem}")


def split_sizes(fractions: Any, count: int, path: str | Path = PARAMS_NAME) -> list[int]:
    """How many of a shape's ``count`` objects each of ``SPLITS`` gets: the cuts at the rounded
    cumulative ``fractions`` (``train.split``); an InputError naming ``path`` unless they are
    the three fractions adding up to 1."""
    if not (isinstance(fractions, Mapping) and set(fractions) == set(SPLITS)
            and np.isclose(sum(float(yaml_number(fractions[s])) for s in SPLITS), 1.0)):
        raise InputError(path, f"train.split must be the fractions {', '.join(SPLITS)} "
                               f"adding up to 1, got {fractions!r}")
    stops = np.round(np.cumsum([float(yaml_number(fractions[s])) for s in SPLITS]) * count)
    return np.diff(stops, prepend=0).astype(int).tolist()


def _numbers_from_text(params: dict[str, Any]) -> None:
    """Each number of ``params`` that YAML read as text (``1e-3``, with no dot) as the float it
    spells, in place, so that every stage reads a number (the rules took it as one)."""
    for pattern, rule in RULES.items():
        if rule.kind not in ("number", "pair", "range"):
            continue
        for _, group, key in list(slots_at(params, pattern.split("."))):
            value = group[key]
            if rule.kind == "number" and isinstance(value, str) and value not in rule.choices:
                group[key] = yaml_number(value)
            elif rule.kind != "number" and any(isinstance(v, str) for v in value):
                group[key] = [yaml_number(v) if isinstance(v, str) else v for v in value]


class _UniqueKeyLoader(yaml.SafeLoader):
    """YAML's safe loader, but a key written twice in one mapping is an error (the safe loader
    keeps the last in silence: a second ``label:`` group replaced the whole first one). Keys
    that a merge (``<<:``) brings in may still be overridden, as YAML means."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, Any] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    earlier = seen.setdefault(key, key_node)
                except TypeError:  # an unhashable key: the safe loader's own error follows
                    continue
                if earlier is not key_node:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"the key {key!r} is written twice (lines "
                                    f"{earlier.start_mark.line + 1} and "
                                    f"{key_node.start_mark.line + 1}): the second would replace "
                                    "the first", key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


def load_params(path: str | Path | None = None) -> dict[str, Any]:
    """The whole of ``params.yaml`` as a dict (``path`` defaults to the repository's), its
    values checked (``RULES``); errors name the file as given, the repository's as ``PARAMS_NAME``
    (as the checks made later, in the stages, name it)."""
    path, source = (PARAMS_FILE, PARAMS_NAME) if path is None else (Path(path), path)
    try:
        with open(path, encoding="utf-8") as fh:
            params = yaml.load(fh, Loader=_UniqueKeyLoader)
    except OSError as exc:
        raise InputError(source, f"cannot read parameters: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise InputError(source, f"not valid YAML: {str(exc).splitlines()[0]}") from None
    except RecursionError:
        raise InputError(source, "not valid YAML: nested too deeply") from None
    if not isinstance(params, dict) or "base" not in params:
        raise InputError(source, "expected a mapping with a 'base' group")
    check_values(params, source)
    _numbers_from_text(params)
    return params


def _key_to_int(key: str | int) -> int:
    if isinstance(key, (int, np.integer)):
        return int(key)
    return zlib.crc32(str(key).encode("utf-8"))


def seed_sequence(seed: int, *keys: str | int) -> np.random.SeedSequence:
    """A SeedSequence for ``base.seed`` and a path of names, stable across runs and machines."""
    return np.random.SeedSequence([int(seed), *(_key_to_int(k) for k in keys)])


def rng(seed: int, *keys: str | int) -> np.random.Generator:
    """A NumPy generator for ``base.seed`` and a path of names, e.g. ``rng(seed, "generate", oid)``."""
    return np.random.default_rng(seed_sequence(seed, *keys))


def int_seed(seed: int, *keys: str | int) -> int:
    """A 31-bit integer seed (for torch, Lightning, pybullet) derived like :func:`rng`."""
    return int(seed_sequence(seed, *keys).generate_state(1, dtype=np.uint32)[0] & 0x7FFFFFFF)
