"""The versioned report: every stage's figures merged into one page and one metrics file.

The ``report`` stage reads the metrics each stage wrote (``reports/metrics/<stage>.json``), the
figures in ``reports/figures/<stage>/``, ``params.yaml`` and, when the ablation queue has run,
``reports/ablations.json``; it writes ``reports/metrics.json`` (all metrics under their stage's
name) and ``reports/report.md`` (figures beside the text, linked relatively so the page reads on
its own). It computes nothing new: every number on the page is one a stage measured.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import yaml

from stablegrasp.errors import InputError
from stablegrasp.params import number
from stablegrasp.shapes import KINDS
from stablegrasp.sim import FAILURES, GRASP_NAMES
from stablegrasp.storage import atomic_path, load_json, save_json

#: The paper's timings: analytic search of one scene, and its network.
PAPER_ANALYTIC_S = 600.0
PAPER_NETWORK_S = 0.5

Metrics = Mapping[str, Any]


class Record(Mapping[str, Any]):
    """A JSON object of the metrics file at ``path``, or one nested in it at ``keys``, that names
    the file and the keys when a value is of the wrong kind, so that a broken metrics file is
    one line, never a traceback of the report.

    A nested object comes back as a Record and a list as a list of them. ``get(key, default)``
    with a default refuses a value of another kind than the default's (an object, a list, a
    string; null reads as absent); ``require(key, kind)`` also refuses an absent one,
    ``records(key)`` a list of anything but objects, and ``numbers(key, count)`` anything but
    ``count`` numbers; :func:`_number` reads a number or None where it is absent. A value that a
    table only prints is printed as the file holds it.
    """

    def __init__(self, data: Mapping[str, Any], path: Path, keys: tuple[str, ...] = ()) -> None:
        self._data, self.path, self.keys = data, Path(path), keys

    def __getitem__(self, key: str) -> Any:
        return _wrap(self._data[key], self.path, (*self.keys, key))

    def __iter__(self):
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __repr__(self) -> str:
        return repr(self._data)

    def get(self, key: str, default: Any = None) -> Any:
        """``self[key]``, ``default`` where it is absent or null."""
        if self._data.get(key) is None:
            return default
        return self[key] if default is None else self.require(key, type(default))

    def require(self, key: str, kind: type) -> Any:
        """``self[key]``, which must be there and of ``kind`` (dict, list, str or float: any
        number)."""
        if key not in self._data:
            raise InputError(self.path, f"lacks {'.'.join((*self.keys, key))}")
        test, what = _KINDS[kind]
        if not test(self._data[key]):
            raise self._wrong(key, what, self._data[key])
        return self[key]

    def records(self, key: str) -> list["Record"]:
        """``self[key]``, a list of objects; [] where it is absent or null."""
        rows = self.get(key, [])
        for i, row in enumerate(self._data.get(key) or []):
            if not isinstance(row, dict):
                raise self._wrong(f"{key}.{i}", "a JSON object", row)
        return rows

    def numbers(self, key: str, count: int) -> list[float]:
        """``self[key]``, which must be a list of ``count`` numbers."""
        values = self.require(key, list)
        if len(values) != count or not all(map(number, values)):
            raise self._wrong(key, f"{count} numbers", self._data[key])
        return values

    def _wrong(self, key: str, what: str, value: Any) -> InputError:
        """The error for ``value`` at ``key`` (dotted below this record), which is not ``what``."""
        return InputError(self.path, f"{'.'.join((*self.keys, key))} must be {what}, got "
                                     f"{json.dumps(value)[:40]}")


#: What ``Record.require`` accepts for each kind: a test of the value as read, and its name.
_KINDS: dict[type, tuple[Callable[[Any], bool], str]] = {
    dict: (lambda v: isinstance(v, dict), "a JSON object"),
    list: (lambda v: isinstance(v, list), "a list"),
    str: (lambda v: isinstance(v, str), "a string"),
    float: (number, "a number")}


def _wrap(value: Any, path: Path, keys: tuple[str, ...]) -> Any:
    """``value`` read from ``path`` at ``keys``: an object as a Record, a list element by
    element."""
    if isinstance(value, dict):
        return Record(value, path, keys)
    if isinstance(value, list):
        return [_wrap(v, path, (*keys, str(i))) for i, v in enumerate(value)]
    return value


def fmt(value: Any, digits: int = 3) -> str:
    """A number for a table: ``digits`` significant figures, '–' for missing or NaN; an interval
    [low, high] as "low to high"."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (list, tuple)):
        return " to ".join(fmt(v, digits) for v in value)
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            return "–"
        if isinstance(value, int) or abs(value) >= 100 or float(value).is_integer():
            return f"{value:.0f}"
        return f"{value:.{digits}g}"
    return str(value)


def table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> list[str]:
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in rows]
    return lines + [""]


def figure(report_dir: Path, path: Path, caption: str) -> list[str]:
    """An image line, linked relative to the report; a note where the stage drew none."""
    if not path.exists():
        return [f"*({caption}: no figure at `{path.as_posix()}`)*", ""]
    return [f"![{caption}]({Path(os.path.relpath(path, report_dir)).as_posix()})", ""]


def _get(metrics: Metrics, *keys: str, default: Any = None) -> Any:
    """``metrics[k1][k2]...``, ``default`` where a key is absent; on the way, a value that is
    not an object is an InputError naming its file (:meth:`Record.get`)."""
    node: Any = metrics
    for key in keys[:-1]:
        node = node.get(key, {})
    return node.get(keys[-1], default)


def _records(metrics: Metrics, key: str) -> list[Record]:
    """The list of objects at ``key`` (:meth:`Record.records`); [] under a stage with no
    metrics."""
    return metrics.records(key) if isinstance(metrics, Record) else []


def _number(metrics: Metrics, *keys: str) -> float | None:
    """The number at ``keys`` under ``metrics``, None where it is absent or null; any other kind
    is an InputError naming its file."""
    parent = _get(metrics, *keys[:-1], default={}) if len(keys) > 1 else metrics
    return None if parent.get(keys[-1]) is None else parent.require(keys[-1], float)


def _per_shape(by_kind: Metrics, keys: tuple[str, ...]) -> list[list[Any]]:
    """One table row per shape: its name, then ``by_kind[shape][key]`` for each of ``keys``."""
    return [[k] + [_get(by_kind, k, key) for key in keys] for k in KINDS]


def dataset_section(m: Metrics, figures: Path, report_dir: Path) -> list[str]:
    gen, kp = m.get("generate", {}), m.get("keypoints", {})
    out = ["## The dataset", ""]
    sources = ", ".join(map(str, gen.get("sources", [])))
    out += [f"{fmt(gen.get('objects'))} objects ({len(KINDS)} shapes), two dense clouds of "
            f"{fmt(gen.get('points'))} points each ({sources}), and "
            f"{fmt(kp.get('count'))} keypoints per cloud ({kp.get('method', '–')}). Generated in "
            f"{fmt(gen.get('seconds'))} s, keypoints in {fmt(kp.get('seconds'))} s, on this "
            "machine's two cores.", ""]
    rows = []
    for kind in KINDS:
        k = _get(gen, "by_kind", kind, default={})
        drawn, sizes = k.get("sizes", {}), []
        for name in sorted(drawn):
            lo, hi = drawn.numbers(name, 2)
            sizes.append(f"{name} {lo:.2f}–{hi:.2f}" if "ratio" in name
                         else f"{name} {lo * 100:.1f}–{hi * 100:.1f} cm")
        dist = k.get("stitched_to_mesh_m", {})
        median, p95 = _number(dist, "median"), _number(dist, "p95")
        rows.append([kind, k.get("objects"), ", ".join(sizes),
                     None if median is None else median * 1000,
                     None if p95 is None else p95 * 1000])
    out += table(["shape", "objects", "sizes drawn", "stitched to mesh, median (mm)",
                  "p95 (mm)"], rows)
    out += figure(report_dir, figures / "dataset" / "contact_sheet.png",
                  "Two objects of each shape: mesh, stitched cloud, keypoints and normals")
    return out


def labels_section(m: Metrics, figures: Path, report_dir: Path) -> list[str]:
    lab = m.get("label", {})
    per_cloud = lab.get("seconds_per_cloud", {})
    err = lab.get("direction_set_error", {})
    coarse = lab.get("coarse_error", {})
    out = ["## The labels", ""]
    out += [f"S of Eq. 1-3 for every keypoint pair of {fmt(lab.get('clouds'))} clouds: median "
            f"{fmt(per_cloud.get('median'))} s a cloud on one core, "
            f"{fmt(per_cloud.get('total'))} s of work in all. The last run computed "
            f"{fmt(lab.get('computed'))} of them (the others were current) in "
            f"{fmt(lab.get('wall_seconds'))} s on {fmt(lab.get('n_jobs'))} workers (backend "
            f"{lab.get('backend', '–')}). Most pairs cannot hold the object against its weight "
            "(S = 0):", ""]
    out += table(["shape", "pairs that can hold", "mean best S", "direction-set error of S"],
                 [[k, _get(lab, "holding_fraction", k), _get(lab, "mean_best_S", k),
                   _get(err, "by_shape", k)] for k in KINDS])
    out += [f"The direction-set error is the relative difference of the best pairs' S at "
            f"{fmt(coarse.get('full_directions'))} directions against "
            f"{fmt(err.get('reference_directions'))} (median {fmt(err.get('median'))}, max "
            f"{fmt(err.get('max'))}). Pairs far below an object's best keep a coarser estimate: "
            f"median error {fmt(_get(coarse, 'directions_128', 'median'))} at 128 directions, "
            f"{fmt(_get(coarse, 'directions_512', 'median'))} at 512 (over "
            f"{fmt(coarse.get('pairs'))} refined pairs).", ""]
    for kind in KINDS:
        out += figure(report_dir, figures / "labels" / f"{kind}.png",
                      f"{kind}: best five pairs coloured by S, and the S matrix")
    return out


def _shapes(names: Sequence[str]) -> str:
    return ", ".join(str(n).replace("_", " ") for n in names) or "none"


def claims_lines(claims: Metrics) -> list[str]:
    """The issue's three claims as the simulate stage checked them (``sim.experiments.claims``)."""
    if not claims:
        return []
    fig10, rho, net = (claims.require(k, dict) for k in ("fig10", "spearman", "network"))
    met, below, met_net, near = (part.require(k, list) for part, k in (
        (rho, "met"), (rho, "interval_below"), (net, "met"), (net, "within_resolution")))
    shapes = len(KINDS)
    return [f"The claims of the paper that this experiment checks, on the figures below (the "
            f"bisection tells critical masses apart to {fmt(claims.get('resolution'))} kg):", "",
            f"* **Fig. 10:** the longer span holds the heavier ball in "
            f"{fmt(fig10.get('longer_holds_more'))} of {fmt(fig10.get('boxes'))} boxes, and S "
            f"agrees with the ordering in {fmt(fig10.get('S_agrees'))}.",
            f"* **rho(S, critical mass) at least {fmt(rho.get('threshold'))}:** on "
            f"{len(met)} of {shapes} shapes ({_shapes(met)}); the whole 95 % "
            f"interval lies below it on {len(below)} ({_shapes(below)}).",
            f"* **The network's grasp at least {fmt(net.get('of_best'))} of the analytic best's "
            f"critical mass and above the intuitive grasp's:** on {len(met_net)} of {shapes} "
            f"shapes ({_shapes(met_net)}); of the others, within the bisection's resolution "
            f"of it on {len(near)} ({_shapes(near)}).", ""]


def glance_lines(m: Metrics) -> list[str]:
    """The pipeline's main figures that the data decide (not the machine's timings): per shape
    the predictor's mean stability ratio and the physics' rho and critical masses, then the
    paper's claims counted. The README's "Results at a glance" is these lines of the metrics in
    ``reports/metrics/`` (``tests/test_report.py`` holds it to them)."""
    pred, sim = m.get("predictor", {}), m.get("simulate", {})
    if not pred and not sim:
        return []
    rows = [[kind, _get(pred, kind, "stability_ratio"), _get(pred, kind, "success_at_0.9"),
             _get(sim, kind, "spearman"), _get(sim, kind, "spearman_interval"),
             *(_get(sim, kind, grasp) for grasp in ("network", "analytic_best", "intuitive",
                                                     "random"))] for kind in KINDS]
    out = table(["shape", "mean stability ratio", "success@0.9", "rho(S, critical mass)",
                 "95 % interval", "critical mass (kg): network", "analytic best", "intuitive",
                 "random"], rows)
    claims = sim.get("claims", {})
    if claims:
        shapes = len(KINDS)
        fig10, rho, net = (claims.require(k, dict) for k in ("fig10", "spearman", "network"))
        met, met_net = rho.require("met", list), net.require("met", list)
        out += [f"The paper's claims: Fig. 10's longer span holds the heavier ball in "
                f"{fmt(fig10.get('longer_holds_more'))} of {fmt(fig10.get('boxes'))} boxes (S "
                f"agrees in {fmt(fig10.get('S_agrees'))}); rho at least "
                f"{fmt(rho.get('threshold'))} on {len(met)} of {shapes} shapes ({_shapes(met)}); "
                f"the network's grasp at least {fmt(net.get('of_best'))} of the analytic best's "
                f"critical mass and above the intuitive grasp's on {len(met_net)} of {shapes} "
                f"({_shapes(met_net)}).", ""]
    return out


def glance_section(m: Metrics, figures: Path, report_dir: Path) -> list[str]:
    """The report's first section: :func:`glance_lines`, then this run's speeds."""
    lines = glance_lines(m)
    if not lines:
        return []
    pred, speed = m.get("predictor", {}), m.get("speed", {})
    return (["## At a glance", "",
             "The stability ratio is the predictor's top grasp's S over the best keypoint "
             "pair's, averaged over the test split; rho is over the validity grasps and the "
             "critical masses are medians over the simulated test objects (the physics, "
             "below).", ""] + lines +
            [f"On this machine the predictor answered in {fmt(pred.get('latency_ms'))} ms a cloud "
             f"(median), and the analytic search's fast traversal was "
             f"{fmt(speed.get('ratio_wall'))} times faster than the paper's literal method.", ""])


def runs_lines(sim: Metrics) -> list[str]:
    """How many times the simulate stage bisected each grasp (``simulate.repeats``), when more
    than once."""
    repeats, jitter = (_number(sim, "runs", key) for key in ("repeats", "jitter"))
    if repeats is None or repeats < 2:
        return []
    return [f"Every grasp was bisected {fmt(repeats)} times (`simulate.repeats`), the first as "
            f"planned and each other with both contacts moved by "
            f"{fmt(None if jitter is None else jitter * 1e6)} um in random directions; every "
            "figure below is of each grasp's median run, and the table gives how alike the runs "
            "rank the validity grasps and how far one grasp's critical mass spreads over them.", ""]


def physics_section(m: Metrics, figures: Path, report_dir: Path) -> list[str]:
    sim = m.get("simulate", {})
    out = ["## The physics: critical ball mass in pybullet", ""]
    out += runs_lines(sim)
    out += claims_lines(sim.get("claims", {}))
    if sim.get("claims"):
        out += ["How far the claims hang on the knock's aim (`simulate.aim_along_axis`, "
                "`simulate.aim_below`) and side (`simulate.knock_side`) is measured apart, by "
                "rerunning this stage as DVC "
                "experiments: the README's section \"The knock's geometry\".", ""]
    columns = {"spearman": "Spearman S", "spearman_interval": "Spearman S, 95 % interval",
               "spearman_epsilon": "Spearman epsilon", "spearman_literal": "Spearman literal",
               "spearman_gripped": "Spearman S at the pads",
               "spearman_knock": "Spearman knock capacity",
               "spearman_knock_gripped": "Spearman knock capacity at the pads",
               "spearman_hang": "Spearman centre of mass below the line",
               "spearman_between_runs": "Spearman between runs",
               "critical_mass_sd": "sd over runs (kg)"}
    literal = any(_get(sim, k, "spearman_literal") is not None for k in KINDS)
    if not literal:  # simulate.literal_measure off (the default): the column would be empty
        del columns["spearman_literal"]
    if all(_get(sim, k, "critical_mass_sd") is None for k in KINDS):  # one run (the default)
        del columns["spearman_between_runs"], columns["critical_mass_sd"]
    out += ["Median critical ball mass (kg) over the simulated test objects of each shape, by "
            "grasp, and Spearman's rank correlation of S (and of the Ferrari-Canny epsilon"
            + (" and the paper's literal measure" if literal else
               "; the paper's literal measure with `simulate.literal_measure` on") +
            ") with the critical mass over grasps of one object "
            "spanning the range of S (`simulate.validity_objects`; where an object has too few "
            "that the Panda can execute, the next test objects make up the rest, as the gate "
            "table counts, and rho is taken within each object and pooled, weighted by their "
            "grasps), with the 95 % bootstrap interval of S's; then S at the contacts the "
            "flat pads actually made (the grasp the hand executed), and the "
            "model's capacity against the knock itself (the largest push along the wrench the "
            "ball applied that the pair resists: one ray of the domain that S averages over), "
            "at the planned contacts and at the contacts the flat pads actually made; the last "
            "is not the model's: how far the centre of mass hangs below the grasp line, which "
            "S does not see (gravity rights a hanging object that the knock turns). "
            "The network's grasp is the "
            "predictor's top grasp as `stablegrasp predict` returns it (with the physics check "
            "of `predict.refine`); the S of every grasp takes the mesh's contact normals (a "
            "face's, or on a convex edge its normal cone's nearest the grasp axis):", ""]
    out += table(["shape", "network", "analytic best", "intuitive", "random", *columns.values()],
                 _per_shape(sim, (*GRASP_NAMES, *columns)))
    out += ["The model's verdict on the same four grasps: their median S (keypoint pairs are a "
            "sample of the surface, so where the intuitive pinch through the centroid scores "
            "above the best pair the network can at most tie it by the model):", ""]
    out += table(["shape", "network", "analytic best", "intuitive", "random"],
                 _per_shape(sim, tuple(f"{n}_S" for n in GRASP_NAMES)))
    out += ["The model's gate (S = 0: the pair cannot hold the object) against the physics: of "
            "the validity grasps (S > 0) and of `simulate.zero_grasps` random pairs that the "
            "labels score S = 0, on the same object, the fraction held after the lift and the "
            "median critical mass (kg), and Spearman's rho over both sets together:", ""]
    out += table(["shape", "S > 0 grasps", "on objects", "held", "median critical mass",
                  "S = 0 grasps", "held", "median critical mass", "Spearman S with the S = 0 grasps"],
                 _per_shape(sim, ("validity_feasible", "validity_on_objects", "validity_held",
                                  "validity_critical_mass", "zero_grasps", "zero_held",
                                  "zero_critical_mass", "spearman_with_zero")))
    out += ["How the validity grasps gave way, at the lightest ball that broke each: slip (the "
            "object moved past `simulate.slip_tolerance` in the hand), spin (it turned about the "
            "grasp axis: torsion at the pads, which the span between them does not change) or "
            "tilt (it turned across the axis, against the pads' friction couple, which grows "
            "with the span); beside them Spearman's rho of the object's moment of inertia about "
            "the grasp line with the critical mass (a knock that spins the object meets that "
            "inertia before the pads' torsion; S, a quasi-static measure, does not see it):", ""]
    out += table(["shape", *FAILURES, "Spearman inertia about the grasp line"],
                 [[k, *(_get(sim, k, "validity_failures", mode) for mode in FAILURES),
                   _get(sim, k, "spearman_spin_inertia")] for k in KINDS])
    rows = []
    for row in _records(sim, "fig10"):
        paper = row.get("paper", {})
        size = row.numbers("size", 3) if row.get("size") is not None else []
        rows.append([row.get("index"), " x ".join(f"{v * 100:g}" for v in size),
                     paper.get("short"), paper.get("long"), _get(row, "short", "critical_mass"),
                     _get(row, "long", "critical_mass"), _get(row, "short", "S"),
                     _get(row, "long", "S"), row.get("longer_holds_more"), row.get("S_agrees"),
                     *(f"{fmt(_get(row, span, 'failure'))}, {fmt(_inertia(row, span))}, "
                       + "+".join(map(str, _get(row, span, "pad_point_counts") or ["–"]))
                       for span in ("short", "long"))])
    out += ["### Fig. 10 of the paper, side by side", "",
            "Five boxes grasped through the centroid across the shorter and the longer horizontal "
            "side. The absolute masses depend on the simulator, the ball and the track; the "
            "ordering is what carries over. The last two columns say how each grasp gave way, "
            "the box's moment of inertia about its grasp line (1e-5 kg m^2) and how many "
            "contact points pybullet gave each pad (a pad that meets the face at one point "
            "resists a spin by its spinning friction alone, with no patch).", ""]
    out += table(["box", "size (cm)", "paper short (kg)", "paper long (kg)", "ours short (kg)",
                  "ours long (kg)", "S short", "S long", "longer holds more", "S agrees",
                  "short: gave way, inertia, pad points", "long: gave way, inertia, pad points"],
                 rows)
    out += ["The simulator's own fidelity is measured apart: `benchmarks/probe_torsion.py` ramps a "
            "torque about the grasp axis of a held object and prints where pybullet's pinch gives "
            "way beside the model's torsion limit, with pybullet's cone friction on (the default) "
            "and off. Two defects it shows are documented in `stablegrasp.sim.scene`: the flat "
            "pads' contact patch adds torsion of its own, and with cone friction on an object of "
            "small inertia about the grasp axis does not turn in the hand at all; with it off, "
            "pybullet ignores spinning friction (the `cone-friction-off` ablation below). How "
            "far each box's ordering survives moving the grasp line a millimetre or a few up or "
            "down is measured apart too, by `benchmarks/probe_fig10.py`.", ""]
    for name, caption in (("film_strip.png", "One trial: before, at impact, after"),
                          ("critical_mass.png", "Critical mass by grasp and shape"),
                          ("stability_vs_mass.png", "S against critical mass, per shape")):
        out += figure(report_dir, figures / "simulate" / name, caption)
    return out


def _inertia(row: Metrics, span: str) -> float | None:
    """A Fig. 10 row's moment of inertia about the grasp line of ``span``, in 1e-5 kg m^2."""
    value = _number(row, span, "spin_inertia")
    return None if value is None else value * 1e5


def predictor_section(m: Metrics, figures: Path, report_dir: Path) -> list[str]:
    pred, train = m.get("predictor", {}), m.get("train", {})
    out = ["## The predictor: L2G with a DeCo encoder", ""]
    out += [f"Trained {fmt(train.get('epochs'))} epochs in {fmt(train.get('seconds'))} s on this "
            "machine's CPU (best epoch "
            f"{fmt(train.get('best_epoch'))}); every run is in MLflow (`mlflow ui "
            "--backend-store-uri sqlite:///mlflow.db`, experiment `stablegrasp`, model "
            "`stablegrasp-l2g` in the registry).", ""]
    out += figure(report_dir, figures / "train" / "curves.png", "Training curves")
    out += ["On the test split, the **stability ratio** is S of the predictor's top grasp (its "
            "contacts snapped to the mesh, with the contact normals of the mesh: a face's, or "
            "on an edge the direction of its normal cone nearest the grasp axis) over the best "
            "keypoint pair's S; success@0.9 is the share of objects at 0.9 or more. The "
            "predictor's grasp comes from the physics check of the network's candidates "
            "(`predict.refine`, `stablegrasp.refinement`): pairs closed along lines as finger "
            "pads would meet the cloud, through the candidates and along horizontal lines "
            "through the centre of mass, scored by the analytic S on the cloud, with a short "
            "local search. Beside it, the network's own top grasp (its classifier's order, no "
            "check) and the check on the centroid lines alone (no network), so that the table "
            "shows what each part adds. L2G's rule-based success and coverage (within 25 mm and "
            "30 degrees of a positive) follow:", ""]
    keys = ("stability_ratio", "success_at_0.9", "stability_ratio_network",
            "success_at_0.9_network", "stability_ratio_centroid", "success_at_0.9_centroid",
            "rule_success", "coverage", "objects")
    out += table(["shape", "mean stability ratio", "success@0.9", "network alone: ratio",
                  "network alone: success@0.9", "centroid lines alone: ratio",
                  "centroid lines alone: success@0.9", "rule success", "coverage",
                  "test objects"],
                 _per_shape(pred, keys))
    out += [f"Inference: median {fmt(pred.get('latency_ms'))} ms a cloud on one core with the "
            f"physics check, {fmt(pred.get('latency_network_ms'))} ms for the network alone.", ""]
    for name in sorted(p.name for p in (figures / "predictor").glob("*.png")):
        out += figure(report_dir, figures / "predictor" / name, name[:-4].replace("_", " "))
    return out


def speed_section(m: Metrics, figures: Path, report_dir: Path) -> list[str]:
    speed, pred, lab = m.get("speed", {}), m.get("predictor", {}), m.get("label", {})
    med = speed.get("median", {})
    latency, network = _number(pred, "latency_ms"), _number(pred, "latency_network_ms")
    out = ["## Speed, side by side on this machine", "",
           "Seconds per scene (one object, its 50 keypoints: 1225 pairs), one core, warm; the "
           "literal method timed on a sample of pairs and scaled to all of them:", ""]
    out += table(["method", "this machine (s)", "paper (s)"], [
        ["analytic search, fast traversal", med.get("fast_wall_s"), None],
        ["analytic search, the paper's literal method", med.get("literal_wall_s"),
         PAPER_ANALYTIC_S],
        ["network (L2G + DeCo)", None if network is None else network / 1000.0, PAPER_NETWORK_S],
        ["network + physics check (the predictor's default)",
         None if latency is None else latency / 1000.0, None]])
    out += [f"The fast traversal is {fmt(speed.get('ratio_wall'))} times faster than the literal "
            f"method (CPU time: {fmt(speed.get('ratio_cpu'))} times). Labelling all "
            f"{fmt(lab.get('clouds'))} clouds is {fmt(_get(lab, 'seconds_per_cloud', 'total'))} s "
            f"of one core's work, spread over {fmt(lab.get('n_jobs'))} workers.", ""]
    out += table(["shape", "fast (s)", "literal (s)", "pairs that hold", "pairs refined"],
                 _per_shape(speed.get("by_kind", {}),
                            ("fast_wall_s", "literal_wall_s", "holding", "refined")))
    return out


def ablations_section(m: Metrics, figures: Path, report_dir: Path) -> list[str]:
    rows = m.get("ablations") or []
    out = ["## Ablations", ""]
    if not rows:
        return out + ["The ablation queue has not been run in this checkout: `make ablations` "
                      "runs it (the README's Ablations section) and this section then compares "
                      "the experiments.", ""]
    profile = next((r.get("params", {}) for r in rows if r.get("name") == "baseline"), {})
    out += ["Each experiment is the defaults with one change, on the reduced profile "
            f"{', '.join(f'`{k}={v}`' for k, v in profile.items()) or '(none)'} (the README's "
            "Ablations section). On that profile the network trains on a few dozen objects: its "
            "own ratio (network alone) shows the pipeline running, not what the change does to "
            "a trained network, and the predictor's ratio (with the physics check) is mostly the "
            "check's; the labels and the physics answer the questions. Each row ran on the code of the "
            "commit beside it (rows without one were collected before commits were recorded).",
            ""]

    def mean_over_shapes(metrics: Metrics, stage: str, key: str) -> float | None:
        return _mean({k: _get(metrics, stage, k, key) for k in KINDS})

    table_rows = []
    for row in rows:
        stages = row.get("metrics", {})
        metrics = {Path(name).stem: stages.get(name, {}) for name in stages}
        change = {k: v for k, v in row.get("params", {}).items() if k not in profile}
        table_rows.append([row.get("name"),
                           ", ".join(f"{k}={v}" for k, v in change.items()) or "none",
                           row.get("state", "done"), row.get("commit", "")[:7] or None,
                           _mean(_get(metrics, "label", "holding_fraction")),
                           _mean(_get(metrics, "label", "mean_best_S")),
                           mean_over_shapes(metrics, "simulate", "spearman"),
                           mean_over_shapes(metrics, "predictor", "stability_ratio"),
                           mean_over_shapes(metrics, "predictor", "stability_ratio_network")])
    return out + table(["experiment", "change", "state", "commit", "pairs that hold", "best S",
                        "Spearman S", "stability ratio", "network alone"],
                       table_rows) + ["(Means over the six shapes.)", ""]


def _mean(by_kind: Any) -> float | None:
    if not isinstance(by_kind, Mapping):
        return None
    values = [v for v in by_kind.values() if isinstance(v, (int, float))]
    return sum(values) / len(values) if values else None


SECTIONS: tuple[Callable[[Metrics, Path, Path], list[str]], ...] = (
    glance_section, dataset_section, labels_section, predictor_section, physics_section,
    speed_section, ablations_section)


def params_section(params: Mapping[str, Any]) -> list[str]:
    return ["## Parameters", "", "The `params.yaml` this report was made with:", "", "```yaml",
            yaml.safe_dump(dict(params), sort_keys=False).rstrip(), "```", ""]


def load_metrics(metrics_dir: Path) -> dict[str, Any]:
    """Every ``<stage>.json`` in ``metrics_dir`` under its stage's name; one that is not a JSON
    object is an InputError naming it (a value of the wrong kind inside one is named where the
    report reads it: :class:`Record`)."""
    metrics = {}
    for path in sorted(Path(metrics_dir).glob("*.json")):
        metrics[path.stem] = load_json(path)
        if not isinstance(metrics[path.stem], dict):
            raise InputError(path, "expected a JSON object: a stage's metrics by name")
    return metrics


def build_report(metrics_dir: str | Path, figures_dir: str | Path, params: Mapping[str, Any],
                 report_path: str | Path, merged_path: str | Path,
                 ablations_path: str | Path | None = None) -> dict[str, Any]:
    """Write the merged metrics and the report; returns the merged metrics."""
    report_path, figures_dir = Path(report_path), Path(figures_dir)
    metrics = load_metrics(Path(metrics_dir))
    view: dict[str, Any] = {stage: Record(data, Path(metrics_dir) / f"{stage}.json")
                            for stage, data in metrics.items()}
    if ablations_path is not None and Path(ablations_path).exists():
        metrics["ablations"] = load_json(ablations_path)
        view["ablations"] = Record({"experiments": metrics["ablations"]},
                                   Path(ablations_path)).records("experiments")
    lines = ["# stablegrasp: report", "",
             "Rebuilt by `dvc repro` from the pipeline's own measurements on this machine; every "
             "number below is in `reports/metrics.json`.", ""]
    for section in SECTIONS:
        lines += section(view, figures_dir, report_path.parent)
    lines += params_section(params)
    save_json(merged_path, metrics)
    with atomic_path(report_path, ".md") as tmp:
        tmp.write_text("\n".join(lines), encoding="utf-8")
    return metrics
