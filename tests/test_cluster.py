"""Scale-out on this machine: labelling through a Dask ``LocalCluster`` equals loky's, and a
two-process DDP run (gloo, on the CPU) trains a step of the real LightningModule."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers_cluster import DDP_DEVICES, write_label_inputs
from helpers_labels import assert_same_labels, labels_of
from stablegrasp.labelling import label_dataset
from stablegrasp.params import load_params
from stablegrasp.storage import load_npz

HELPER = Path(__file__).with_name("helpers_cluster.py")


def label_group(**changes) -> dict:
    """The repository's ``label`` group, small enough for a test, with ``changes``."""
    group = copy.deepcopy(load_params()["label"])
    group.update(n_directions=64, n_jobs=2, **changes)
    return group


def test_a_local_dask_cluster_of_minus_one_jobs_has_a_worker_a_core():
    """helper-34: n_jobs -1 (joblib's every core) made a LocalCluster of no worker: a hang."""
    import joblib
    from stablegrasp.labelling import _backend

    from dask.distributed import get_client

    with _backend("dask", "", -1):
        assert len(get_client().scheduler_info()["workers"]) == joblib.cpu_count()


@pytest.mark.slow
def test_dask_labels_equal_loky(tmp_path):
    """Through the stage's own local cluster (empty ``label.scheduler``) and through a running
    scheduler's address, as on a real cluster."""
    from dask.distributed import LocalCluster

    objects, keypoints = write_label_inputs(tmp_path / "data")
    runs = {}
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        for run, backend, scheduler in (("loky", "loky", ""), ("dask-local", "dask", ""),
                                        ("dask-address", "dask", cluster.scheduler_address)):
            out = tmp_path / run
            metrics = label_dataset(objects, keypoints, out / "labels", out / "label.json", None,
                                    label_group(backend=backend, scheduler=scheduler))
            assert metrics["backend"] == backend and metrics["computed"] == metrics["clouds"] == 8
            runs[run] = out / "labels"
    loky = labels_of(runs["loky"])
    assert len(loky) == 8
    assert any(arrays["S"].max() > 0 for arrays in loky.values()), "nothing can hold: vacuous"
    for run in ("dask-local", "dask-address"):
        assert_same_labels(runs["loky"], runs[run])


@pytest.mark.parametrize("silent", [False, True], ids=["refused", "silent"])
def test_unreachable_scheduler_is_an_input_error_and_writes_nothing(tmp_path, monkeypatch, silent):
    """A refused address and one that accepts but never speaks (a hung scheduler) both give the
    one line within ``SERVICE_TIMEOUT``, whatever dask's own connect timeout (30 s here)."""
    import socket

    import dask

    from stablegrasp import labelling
    from stablegrasp.errors import InputError

    objects, keypoints = write_label_inputs(tmp_path / "data", per_kind=1)
    monkeypatch.setattr(labelling, "SERVICE_TIMEOUT", 1.0)
    with socket.socket() as listener, dask.config.set({"distributed.comm.timeouts.connect": "30s"}):
        listener.bind(("127.0.0.1", 0))
        if silent:
            listener.listen()
        address = f"tcp://127.0.0.1:{listener.getsockname()[1]}"  # bound, not listening: refused
        with pytest.raises(InputError, match=f"^params.yaml: label.scheduler: no dask scheduler at "
                                             f"'{address}' within 1 s: "):
            label_dataset(objects, keypoints, tmp_path / "labels", tmp_path / "label.json", None,
                          label_group(backend="dask", scheduler=address))
    assert not (tmp_path / "labels").exists() and not (tmp_path / "label.json").exists()


def test_a_broken_input_read_in_a_worker_process_is_one_input_error(tmp_path):
    """A keypoints file that is not a .npy, read by a loky worker, reaches the stage as the
    worker's InputError naming it (it once broke joblib's process pool: the error did not
    unpickle in the parent)."""
    from stablegrasp.errors import InputError

    objects, keypoints = write_label_inputs(tmp_path / "data", per_kind=2)
    broken = keypoints / "rectangular_prism_001" / "stitched.npy"
    broken.write_text("1 2 3\n", encoding="utf-8")
    with pytest.raises(InputError, match=f"^{broken}: not a NumPy .npy file \\(no .npy header"):
        label_dataset(objects, keypoints, tmp_path / "labels", tmp_path / "label.json", None,
                      label_group(backend="loky"))  # n_jobs 2
    assert not (tmp_path / "label.json").exists()


@pytest.mark.slow
def test_two_process_ddp_on_gloo_trains_a_step(tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [
        str(HELPER.parent), os.environ.get("PYTHONPATH")])), "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, str(HELPER), str(tmp_path)], env=env,
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    ranks = [load_npz(tmp_path / f"rank{r}.npz") for r in range(DDP_DEVICES)]
    for rank in ranks:
        assert int(rank["world_size"]) == DDP_DEVICES and str(rank["backend"]) == "gloo"
        assert np.all(np.isfinite(rank["after"]))
    first, second = ranks
    # Each rank saw its own object (different losses) ...
    assert float(first["loss"]) != float(second["loss"])
    # ... yet the all-reduced gradients leave both with the same weights, moved by the step.
    np.testing.assert_array_equal(first["after"], second["after"])
    assert np.abs(first["after"] - first["before"]).max() > 0
