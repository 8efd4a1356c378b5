"""The pipeline at small scale: determinism (two runs, identical bytes) and a killed ``label``
stage that leaves no corrupt file and resumes to the labels of an uninterrupted run.

The real stage functions run on a tiny params copy (:mod:`helpers_pipeline`) into temporary
folders; no DVC and none of the pipeline's own data are needed.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from helpers_labels import EXACT, LABEL_FILES, assert_same_labels, labels_of
from helpers_pipeline import run_data_stages, run_label_stage, tiny_params

HELPER = Path(__file__).with_name("helpers_pipeline.py")
#: How long the killed run may take to write its first labels, and how many it must write.
KILL_TIMEOUT_S, KILL_AFTER = 120.0, 3


def files_of(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder``: relative path -> bytes."""
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _uninterrupted_run(root: Path) -> Path:
    """One uninterrupted run of generate, keypoints and label under the fresh folder ``root``."""
    params = tiny_params()
    run_data_stages(root, params)
    run_label_stage(root, params)
    return root


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    return _uninterrupted_run(tmp_path_factory.mktemp("run_a"))


@pytest.fixture(scope="module")
def second_run(tmp_path_factory) -> Path:
    return _uninterrupted_run(tmp_path_factory.mktemp("run_b"))


@pytest.mark.slow
def test_two_runs_write_identical_data(reference, second_run):
    for stage in ("objects", "keypoints"):
        a, b = files_of(reference / stage), files_of(second_run / stage)
        assert len(a) > 6 and sorted(a) == sorted(b), stage
        differ = [name for name in a if a[name] != b[name]]
        assert not differ, f"{stage}: different bytes in {differ[:5]}"


@pytest.mark.slow
def test_two_runs_write_identical_label_bytes(reference, second_run):
    assert files_of(reference / "labels") == files_of(second_run / "labels")


@pytest.mark.slow
def test_killed_label_stage_leaves_no_corrupt_file_and_resumes(reference, tmp_path):
    root = tmp_path / "killed"
    for stage in ("objects", "keypoints"):
        shutil.copytree(reference / stage, root / stage)
    total = len(labels_of(reference / "labels"))
    labels = root / "labels"
    proc = subprocess.Popen([sys.executable, str(HELPER), str(root), "0.5"],
                            env={**os.environ, "PYTHONPATH": str(HELPER.parent)},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + KILL_TIMEOUT_S
        while len(labels_of(labels)) < KILL_AFTER and proc.poll() is None:
            assert time.monotonic() < deadline, "the label stage wrote nothing in time"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, "it finished before it was killed"
    written = labels_of(labels)
    assert KILL_AFTER <= len(written) < total, "not killed part way"
    for name, arrays in written.items():  # every file there is whole
        assert set(EXACT) <= set(arrays), name
        assert arrays["S"].shape == (16, 16) and np.isfinite(arrays["S"]).all()

    metrics = run_label_stage(root, tiny_params())

    assert metrics["clouds"] == total and metrics["computed"] == total - len(written)
    stray = [p for p in labels.rglob("*") if p.is_file() and p.name not in LABEL_FILES]
    assert not stray, f"left behind: {stray}"
    assert_same_labels(reference / "labels", labels)


@pytest.mark.slow
def test_a_torn_labels_file_is_recomputed(reference, tmp_path):
    root = tmp_path / "torn"
    for stage in ("objects", "keypoints", "labels"):
        shutil.copytree(reference / stage, root / stage)
    torn = next((root / "labels").rglob("*.npz"))
    torn.write_bytes(torn.read_bytes()[:200])
    metrics = run_label_stage(root, tiny_params())
    assert metrics["computed"] == 1
    assert_same_labels(reference / "labels", root / "labels")
