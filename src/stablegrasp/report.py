"""The versioned report: every stage's figures merged into one page and one metrics file.

The ``report`` stage reads the metrics each stage wrote (``reports/metrics/<stage>.json``), the
figures in ``reports/figures/<stage>/``, ``params.yaml`` and, when the ablation queue has run,
``reports/ablations.json``; it writes ``reports/metrics.json`` (all metrics under their stage's
name) and ``reports/report.md`` (figures beside the text, linked relatively so the page reads on
its own). It computes nothing new: every number on the page is one a stage measured.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import yaml

from stablegrasp.shapes import KINDS
from stablegrasp.storage import atomic_path, load_json, save_json

#: The paper's Fig. 10: box sizes (m) and critical masses (kg) across the shorter / longer side.
PAPER_FIG10 = (
    {"index": 1, "size": [0.03, 0.02, 0.06], "short": 2.31, "long": 2.61},
    {"index": 2, "size": [0.06, 0.04, 0.06], "short": 2.62, "long": 5.28},
    {"index": 3, "size": [0.05, 0.01, 0.06], "short": 2.72, "long": 2.97},
    {"index": 4, "size": [0.05, 0.07, 0.06], "short": 1.57, "long": 3.55},
    {"index": 5, "size": [0.03, 0.02, 0.10], "short": 2.43, "long": 2.60},
)
#: The paper's timings: analytic search of one scene, and its network.
PAPER_ANALYTIC_S = 600.0
PAPER_NETWORK_S = 0.5

Metrics = Mapping[str, Any]


def fmt(value: Any, digits: int = 3) -> str:
    """A number for a table: ``digits`` significant figures, '–' for missing or NaN."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            return "–"
        if isinstance(value, int) or float(value).is_integer() and abs(value) >= 10:
            return f"{int(value):d}"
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
    return [f"![{caption}]({path.relative_to(report_dir).as_posix()})", ""]


def _get(metrics: Metrics, *keys: str, default: Any = None) -> Any:
    node: Any = metrics
    for key in keys:
        if not isinstance(node, Mapping) or key not in node:
            return default
        node = node[key]
    return node


def dataset_section(m: Metrics, figures: Path, report_dir: Path) -> list[str]:
    gen, kp = m.get("generate", {}), m.get("keypoints", {})
    out = ["## The dataset", ""]
    out += [f"{fmt(gen.get('objects'))} objects ({len(KINDS)} shapes), two dense clouds of "
            f"{fmt(gen.get('points'))} points each ({', '.join(gen.get('sources', []))}), and "
            f"{fmt(kp.get('count'))} keypoints per cloud ({kp.get('method', '–')}). Generated in "
            f"{fmt(gen.get('seconds'))} s, keypoints in {fmt(kp.get('seconds'))} s, on this "
            "machine's two cores.", ""]
    rows = []
    for kind in KINDS:
        k = _get(gen, "by_kind", kind, default={})
        sizes = ", ".join(f"{name} {lo * 100:.1f}–{hi * 100:.1f}"
                          for name, (lo, hi) in sorted(k.get("sizes", {}).items()))
        dist = k.get("stitched_to_mesh_m", {})
        rows.append([kind, k.get("objects"), sizes,
                     None if dist.get("median") is None else dist["median"] * 1000,
                     None if dist.get("p95") is None else dist["p95"] * 1000])
    out += table(["shape", "objects", "sizes drawn (cm)", "stitched to mesh, median (mm)",
                  "p95 (mm)"], rows)
    out += figure(report_dir, figures / "dataset" / "contact_sheet.png",
                  "Two objects of each shape: mesh, stitched cloud, keypoints and normals")
    return out


SECTIONS: tuple[Callable[[Metrics, Path, Path], list[str]], ...] = (dataset_section,)


def params_section(params: Mapping[str, Any]) -> list[str]:
    return ["## Parameters", "", "The `params.yaml` this report was made with:", "", "```yaml",
            yaml.safe_dump(dict(params), sort_keys=False).rstrip(), "```", ""]


def load_metrics(metrics_dir: Path) -> dict[str, Any]:
    """Every ``<stage>.json`` in ``metrics_dir`` under its stage's name."""
    return {p.stem: load_json(p) for p in sorted(Path(metrics_dir).glob("*.json"))}


def build_report(metrics_dir: str | Path, figures_dir: str | Path, params: Mapping[str, Any],
                 report_path: str | Path, merged_path: str | Path,
                 ablations_path: str | Path | None = None) -> dict[str, Any]:
    """Write the merged metrics and the report; returns the merged metrics."""
    report_path, figures_dir = Path(report_path), Path(figures_dir)
    metrics = load_metrics(Path(metrics_dir))
    if ablations_path is not None and Path(ablations_path).exists():
        metrics["ablations"] = load_json(ablations_path)
    lines = ["# stablegrasp: report", "",
             "Rebuilt by `dvc repro` from the pipeline's own measurements on this machine; every "
             "number below is in `reports/metrics.json`.", ""]
    for section in SECTIONS:
        lines += section(metrics, figures_dir, report_path.parent)
    lines += params_section(params)
    save_json(merged_path, metrics)
    with atomic_path(report_path, ".md") as tmp:
        tmp.write_text("\n".join(lines), encoding="utf-8")
    return metrics
