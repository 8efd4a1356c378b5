"""The report page and the merged metrics, from a small set of stage metrics."""

import json
import subprocess
from pathlib import Path

import pytest

from stablegrasp.errors import InputError
from stablegrasp.params import REPO_ROOT
from stablegrasp.report import Record, build_report, fmt, glance_lines, load_metrics
from stablegrasp.shapes import KINDS


def _stage_metrics(root):
    metrics = root / "metrics"
    metrics.mkdir()
    (metrics / "generate.json").write_text(json.dumps(
        {"objects": 12, "points": 2000, "seconds": 3.5, "sources": ["sampled", "stitched"],
         "by_kind": {k: {"objects": 2, "sizes": {"radius": [0.015, 0.03], "radius_ratio": [0.5, 0.7]},
                         "stitched_to_mesh_m": {"median": 0.00016, "p95": 0.0006}}
                     for k in KINDS}}))
    (metrics / "predictor.json").write_text(json.dumps(
        {**{k: {"stability_ratio": 0.5 + i / 10, "success_at_0.9": 0.25} for i, k in enumerate(KINDS)},
         "latency_ms": 61.0}))
    (metrics / "simulate.json").write_text(json.dumps(
        {"fig10": [{"index": 1, "size": [0.03, 0.02, 0.06], "paper": {"short": 2.31, "long": 2.61},
                    "short": {"critical_mass": 0.4, "S": 37.6, "failure": "spin",
                              "spin_inertia": 9.45e-6, "pad_point_counts": [2, 1]},
                    "long": {"critical_mass": 1.2, "S": 75.8},
                    "longer_holds_more": True, "S_agrees": True}],
         "sphere": {"spearman": 0.63, "spearman_interval": [0.41, 0.79], "network_S": 305.4,
                    "analytic_best_S": 303.9, "intuitive_S": 305.9, "random_S": 175.5,
                    "validity_failures": {"slip": 3, "spin": 30, "tilt": 7},
                    "spearman_spin_inertia": -0.623},
         "claims": {"resolution": 0.015625,
                    "fig10": {"boxes": 1, "longer_holds_more": 1, "S_agrees": 1},
                    "spearman": {"threshold": 0.7, "met": [], "interval_below": ["sphere"]},
                    "network": {"of_best": 0.9, "met": ["sphere"],
                                "within_resolution": ["two_hemispheres"]}}}))
    figures = root / "figures"
    (figures / "dataset").mkdir(parents=True)
    (figures / "dataset" / "contact_sheet.png").write_bytes(b"\x89PNG")
    return metrics, figures


def test_report_merges_metrics_and_links_figures(tmp_path):
    metrics, figures = _stage_metrics(tmp_path)
    ablations = tmp_path / "ablations.json"
    ablations.write_text("[]")
    report, merged = tmp_path / "out" / "report.md", tmp_path / "out" / "metrics.json"
    build_report(metrics, figures, {"base": {"seed": 3}}, report, merged, ablations)
    text = report.read_text()
    data = json.loads(merged.read_text())
    assert set(data) == {"generate", "predictor", "simulate", "ablations"}
    assert data["predictor"]["latency_ms"] == 61.0
    assert "](../figures/dataset/contact_sheet.png)" in text
    assert "no figure at" in text  # the labels' pictures are missing here, and it says so
    # how each span gave way, its inertia about the grasp line (1e-5 kg m^2) and the pads'
    # contact points; a span without them shows dashes
    assert ("| 1 | 3 x 2 x 6 | 2.31 | 2.61 | 0.4 | 1.2 | 37.6 | 75.8 | yes | yes "
            "| spin, 0.945, 2+1 | –, –, – |") in text
    assert "| sphere | 3 | 30 | 7 | -0.623 |" in text  # how the validity grasps gave way
    assert "| two_hemispheres | 1 |" in text and "radius_ratio 0.50–0.70" in text
    assert "The ablation queue has not been run" in text
    assert "seed: 3" in text
    assert "| sphere | – | – | – | – | 0.63 | 0.41 to 0.79 |" in text
    # no shape has the paper's literal measure (simulate.literal_measure off): no empty column
    assert "Spearman literal" not in text and "with `simulate.literal_measure` on" in text
    assert "| sphere | 305 | 304 | 306 | 176 |" in text  # the four grasps' S
    assert ("the longer span holds the heavier ball in 1 of 1 boxes, and S agrees with the "
            "ordering in 1." in text)
    assert "on 0 of 6 shapes (none); the whole 95 % interval lies below it on 1 (sphere)." in text
    assert "on 1 of 6 shapes (sphere); of the others, within the bisection's resolution" in text
    assert "resolution of it on 1 (two hemispheres)." in text
    # the report opens with the figures at a glance: the predictor's ratio, rho and the masses
    assert text.index("## At a glance") < text.index("## The dataset")
    assert "| sphere | 0.5 | 0.25 | 0.63 | 0.41 to 0.79 | – | – | – | – |" in text
    assert "| cylinder | 0.6 | 0.25 | – | – |" in text
    assert ("rho at least 0.7 on 0 of 6 shapes (none); the network's grasp at least 0.9 of the "
            "analytic best's critical mass and above the intuitive grasp's on 1 of 6 (sphere)."
            in text)
    assert "answered in 61 ms a cloud" in text


def _glance(folder):
    view = {stage: Record(data, folder / f"{stage}.json")
            for stage, data in load_metrics(folder).items()}
    return "\n".join(glance_lines(view)).rstrip("\n")


def _committed_metrics(tmp_path):
    """reports/metrics/ as the checkout's last commit holds it, in ``tmp_path``; None where
    there is no git or no git history."""
    try:
        listed = subprocess.run(["git", "ls-tree", "--name-only", "HEAD", "reports/metrics/"],
                                cwd=REPO_ROOT, capture_output=True, text=True)
    except OSError:  # no git on this machine
        return None
    if listed.returncode != 0 or not listed.stdout.strip():
        return None
    for name in listed.stdout.split():  # relative to REPO_ROOT, also inside a larger repository
        shown = subprocess.run(["git", "show", f"HEAD:./{name}"], cwd=REPO_ROOT,
                               capture_output=True, check=True)
        (tmp_path / Path(name).name).write_bytes(shown.stdout)
    return tmp_path


def test_readme_results_at_a_glance_are_the_metrics(tmp_path):
    """The README's table is glance_lines of reports/metrics/: of the working tree (a change
    that moved the figures brings the README with it: copy the table from reports/report.md),
    or of the last commit (a `dvc repro` on another kind of CPU may rebuild other figures into
    the working tree, and the README speaks of the committed run)."""
    readme = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    start = readme.index("\n", readme.index("<!-- glance:")) + 1
    shown = readme[start:readme.index("<!-- /glance -->")].rstrip("\n")
    committed = _committed_metrics(tmp_path)
    assert shown in {_glance(REPO_ROOT / "reports" / "metrics"),
                     *([_glance(committed)] if committed else [])}


def test_no_glance_without_the_predictor_and_the_physics(tmp_path):
    assert glance_lines({"generate": Record({"objects": 1}, tmp_path / "generate.json")}) == []


def test_literal_measure_has_its_column_when_taken(tmp_path):
    metrics, figures = _stage_metrics(tmp_path)
    sim = json.loads((metrics / "simulate.json").read_text())
    sim["sphere"]["spearman_literal"] = 0.58
    (metrics / "simulate.json").write_text(json.dumps(sim))
    report = tmp_path / "out" / "report.md"
    build_report(metrics, figures, {}, report, tmp_path / "out" / "metrics.json",
                 tmp_path / "none.json")
    text = report.read_text()
    assert "| Spearman epsilon | Spearman literal | Spearman S at the pads |" in text
    assert "| sphere | – | – | – | – | 0.63 | 0.41 to 0.79 | – | 0.58 | – |" in text


def test_repeated_runs_are_said_and_get_their_columns(tmp_path):
    metrics, figures = _stage_metrics(tmp_path)
    report = tmp_path / "out" / "report.md"
    build_report(metrics, figures, {}, report, tmp_path / "out" / "metrics.json",
                 tmp_path / "none.json")
    assert "bisected" not in report.read_text() and "between runs" not in report.read_text()
    sim = json.loads((metrics / "simulate.json").read_text())
    sim["runs"] = {"repeats": 5, "jitter": 1e-6}
    sim["sphere"].update(spearman_between_runs=0.98, critical_mass_sd=0.008)
    (metrics / "simulate.json").write_text(json.dumps(sim))
    build_report(metrics, figures, {}, report, tmp_path / "out" / "metrics.json",
                 tmp_path / "none.json")
    text = report.read_text()
    assert "Every grasp was bisected 5 times (`simulate.repeats`)" in text
    assert "moved by 1 um in random directions" in text
    assert "| Spearman between runs | sd over runs (kg) |" in text
    assert "| 0.98 | 0.008 |" in text
    sim["runs"]["repeats"] = "five"
    (metrics / "simulate.json").write_text(json.dumps(sim))
    with pytest.raises(InputError, match=r"simulate\.json: runs\.repeats must be a number"):
        build_report(metrics, figures, {}, report, tmp_path / "out" / "metrics.json",
                     tmp_path / "none.json")


def test_ablation_rows_are_compared(tmp_path):
    metrics, figures = _stage_metrics(tmp_path)
    ablations = tmp_path / "ablations.json"
    ablations.write_text(json.dumps([{"name": "mu-0.3", "params": {"label.mu": 0.3},
                                      "metrics": {"reports/metrics/label.json":
                                                  {"holding_fraction": {"sphere": 0.1, "cylinder": 0.3}}}}]))
    report = tmp_path / "report.md"
    build_report(metrics, figures, {}, report, tmp_path / "m.json", ablations)
    assert "| mu-0.3 | label.mu=0.3 | done | – | 0.2 | – | – | – |" in report.read_text()


def test_a_metrics_file_that_is_not_an_object_stops_the_report_and_writes_nothing(tmp_path):

    metrics, figures = _stage_metrics(tmp_path)
    (metrics / "simulate.json").write_text("[1, 2]\n")
    with pytest.raises(InputError, match=r"simulate\.json: expected a JSON object"):
        build_report(metrics, figures, {}, tmp_path / "report.md", tmp_path / "m.json")
    assert not (tmp_path / "report.md").exists() and not (tmp_path / "m.json").exists()


def _break(key_path, value):
    """An edit of one stage's metrics: the value at ``key_path`` (stage first) set to ``value``,
    or removed where ``value`` is ``...``."""
    def edit(metrics):
        stage, *keys = key_path
        path = metrics / f"{stage}.json"
        data = json.loads(path.read_text())
        node = data
        for key in keys[:-1]:
            node = node[key]
        if value is ...:
            del node[keys[-1]]
        else:
            node[keys[-1]] = value
        path.write_text(json.dumps(data))
    return edit


@pytest.mark.parametrize("key_path, value, message", [
    (("generate", "by_kind"), [], r"generate\.json: by_kind must be a JSON object, got \[\]"),
    (("generate", "sources"), 3, r"generate\.json: sources must be a list, got 3"),
    (("generate", "by_kind", "sphere", "sizes", "radius"), [0.1],
     r"sizes\.radius must be 2 numbers"),
    (("generate", "by_kind", "sphere", "stitched_to_mesh_m", "median"), "x",
     r"by_kind\.sphere\.stitched_to_mesh_m\.median must be a number, got \"x\""),
    (("simulate", "claims", "fig10"), ..., r"simulate\.json: lacks claims\.fig10"),
    (("simulate", "claims", "spearman", "met"), 3, r"claims\.spearman\.met must be a list"),
    (("simulate", "fig10", 0), 1, r"simulate\.json: fig10\.0 must be a JSON object, got 1"),
    (("simulate", "fig10", 0, "short", "spin_inertia"), "a",
     r"fig10\.0\.short\.spin_inertia must be a number"),
    (("simulate", "sphere"), 4, r"simulate\.json: sphere must be a JSON object"),
    (("predictor", "latency_ms"), "fast", r"predictor\.json: latency_ms must be a number"),
])
def test_a_value_of_the_wrong_kind_stops_the_report_naming_its_file_and_keys(
        tmp_path, key_path, value, message):

    metrics, figures = _stage_metrics(tmp_path)
    _break(key_path, value)(metrics)
    with pytest.raises(InputError, match=message):
        build_report(metrics, figures, {}, tmp_path / "report.md", tmp_path / "m.json")
    assert not (tmp_path / "report.md").exists() and not (tmp_path / "m.json").exists()


@pytest.mark.parametrize("rows, message", [
    ({}, r"ablations\.json: experiments must be a list"),
    ([3], r"ablations\.json: experiments\.0 must be a JSON object"),
    ([{"name": "a", "metrics": {"reports/metrics/label.json": 7}}],
     r"experiments\.0\.metrics\.reports/metrics/label\.json must be a JSON object"),
    ([{"name": "a", "commit": 5}], r"experiments\.0\.commit must be a string"),
])
def test_a_broken_ablations_file_stops_the_report_naming_it(tmp_path, rows, message):

    metrics, figures = _stage_metrics(tmp_path)
    ablations = tmp_path / "ablations.json"
    ablations.write_text(json.dumps(rows))
    with pytest.raises(InputError, match=message):
        build_report(metrics, figures, {}, tmp_path / "report.md", tmp_path / "m.json", ablations)
    assert not (tmp_path / "report.md").exists()


def test_null_reads_as_absent_and_a_printed_value_is_shown_as_the_file_holds_it(tmp_path):
    metrics, figures = _stage_metrics(tmp_path)
    _break(("predictor", "latency_ms"), None)(metrics)
    _break(("simulate", "sphere", "spearman"), "n/a")(metrics)
    report = tmp_path / "report.md"
    build_report(metrics, figures, {}, report, tmp_path / "m.json")
    text = report.read_text()
    assert "Inference: median – ms a cloud" in text
    assert "| sphere | – | – | – | – | n/a |" in text


def test_numbers_are_formatted_for_tables():
    assert fmt(None) == fmt(float("nan")) == "–"
    assert fmt(True) == "yes" and fmt(1234.5) == "1234" and fmt(0.123456) == "0.123" and fmt(3.0) == "3"
    assert fmt([-0.1234, 0.5]) == "-0.123 to 0.5"
