"""dvc.yaml lists, for every stage, each module of the package that its script imports (at any
depth, inside functions too), so that a change to any code a stage runs makes `dvc repro` rerun
it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
STAGES = yaml.safe_load((ROOT / "dvc.yaml").read_text(encoding="utf-8"))["stages"]


def module_file(name: str) -> Path | None:
    """The source file of the package module ``name`` (dotted), or None (a name, not a module)."""
    path = SRC.joinpath(*name.split("."))
    if path.with_suffix(".py").is_file():
        return path.with_suffix(".py")
    return path / "__init__.py" if (path / "__init__.py").is_file() else None


def imported_modules(path: Path) -> set[Path]:
    """The package's modules that ``path`` imports anywhere in it, with their packages'
    ``__init__.py`` (the top one's sets the CPU kernels, ``stablegrasp.kernels``)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for name in names:
            if name.split(".")[0] == "stablegrasp" and (file := module_file(name)):
                parts = name.split(".")
                found |= {f for k in range(1, len(parts)) if (f := module_file(".".join(parts[:k])))}
                found.add(file)
    return found


def code_of(script: Path) -> set[str]:
    """Every package module ``script`` runs (the import closure), relative to the checkout."""
    seen, todo = set(), [script]
    while todo:
        for module in imported_modules(todo.pop()) - seen:
            seen.add(module)
            todo.append(module)
    return {str(m.relative_to(ROOT)) for m in seen}


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_a_stage_depends_on_all_the_code_it_runs(stage):
    deps = STAGES[stage]["deps"]
    script = ROOT / STAGES[stage]["cmd"].split()[1]
    assert str(script.relative_to(ROOT)) in deps
    missing = [f for f in sorted(code_of(script))
               if not any(f == d or f.startswith(d.rstrip("/") + "/") for d in deps)]
    assert missing == [], f"dvc.yaml: stage {stage} runs but does not list {missing}"


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_a_stage_depends_on_no_code_it_does_not_run(stage):
    """A listed module that the stage no longer imports would rerun it for nothing."""
    script = ROOT / STAGES[stage]["cmd"].split()[1]
    code = code_of(script) | {str(script.relative_to(ROOT))}
    unused = [d for d in STAGES[stage]["deps"] if d.endswith(".py") and d not in code
              or (ROOT / d).is_dir() and d.startswith("src/")
              and not any(f.startswith(d.rstrip("/") + "/") for f in code)]
    assert unused == [], f"dvc.yaml: stage {stage} lists {unused}, which it does not run"


def test_the_import_closure_finds_lazy_imports():
    """simulate imports the mechanics inside a function; the closure must see it."""
    assert "src/stablegrasp/mechanics/stability.py" in code_of(ROOT / "stages/simulate.py")


#: ``label`` keys that say how the labels are computed, not what they are.
LABEL_EXECUTION = ("n_jobs", "backend", "scheduler")


@pytest.mark.parametrize("stage", sorted(set(STAGES) - {"label"}))
def test_no_other_stage_reruns_for_how_the_labels_are_computed(stage):
    """Moving `label` onto a dask cluster must not rerun e.g. `speed`'s literal method."""
    params = [p for p in STAGES[stage].get("params", []) if isinstance(p, str)]
    spurious = [p for p in params
                if p == "label" or p in {f"label.{k}" for k in LABEL_EXECUTION}]
    assert spurious == [], f"dvc.yaml: stage {stage} depends on {spurious}"
