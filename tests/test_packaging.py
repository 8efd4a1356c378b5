"""The set-up installs what the project declares, at the versions of ``constraints.txt``."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _name(requirement: str) -> str:
    """The normalised distribution name of a requirement (PEP 503), extras and markers dropped."""
    return re.sub(r"[-_.]+", "-", re.match(r"[A-Za-z0-9._-]+", requirement.strip())[0]).lower()


def test_every_declared_dependency_is_pinned_exactly_in_the_constraints():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = {_name(r) for r in project["dependencies"]}
    declared |= {_name(r) for extra in project["optional-dependencies"].values() for r in extra}
    pinned = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, _, version = line.partition("==")
            assert version and re.fullmatch(r"[0-9][0-9A-Za-z.]*", version), line
            pinned[_name(name)] = version
    assert declared - set(pinned) == set(), "declared but not pinned in constraints.txt"
    assert pinned["torch"] == "2.13.0"  # the CPU build on this machine's disk (Makefile)
    assert "stablegrasp" not in pinned


def test_the_set_up_installs_with_the_constraints():
    makefile = (ROOT / "Makefile").read_text()
    assert "$(STAMP): pyproject.toml constraints.txt" in makefile
    assert re.search(r"pip install -q -c constraints\.txt -e '\.\[test\]'", makefile)
