"""The ablation queue's script: its commands, and collecting ``dvc exp show --json`` output
(samples captured from dvc 3.67 on a toy repository: two finished experiments, one succeeded
and one failed, and the same two while queued)."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import pytest

from helpers_scripts import load_script
from stablegrasp.params import REPO_ROOT, load_params

DATA = Path(__file__).with_name("data")
#: The toy repository's experiments: what each set, as ``ablations/run.py`` would define them.
TOY = {"mu-0.8": {"label.mu": 0.8}, "mu-2": {"label.mu": 2}, "never-run": {"label.mu": 0.1}}
TOY_PROFILE = {"keypoints.count": 50}


@pytest.fixture(scope="module")
def ablations():
    return load_script("ablations/run.py", "ablations_run")


def sample(name: str) -> list:
    return json.loads((DATA / f"dvc_exp_show_{name}.json").read_text())


def test_collect_reads_params_metrics_and_failures(ablations):
    rows = ablations.collect(sample("finished"), TOY, TOY_PROFILE)
    assert [r["name"] for r in rows] == list(TOY)
    ok, failed, missing = rows
    assert ok == {"name": "mu-0.8", "params": {"keypoints.count": 50, "label.mu": 0.8},
                  "metrics": {"reports/metrics/label.json": {
                      "holding": 1.6, "by_kind": {"sphere": {"ratio": 0.9}}}},
                  "commit": "3f948387071c76dda57a972cb4f394d5b8bcc9f8"}
    assert failed["state"] == "failed" and failed["error"] == "Experiment run failed"
    assert failed["metrics"] == {} and failed["params"]["label.mu"] == 2
    assert missing["state"] == "missing" and missing["metrics"] == {}


def test_experiments_reports_the_queue_state(ablations):
    queued = ablations.experiments(sample("queued"))
    assert {name: exp["state"] for name, exp in queued.items()} == {"mu-0.8": "queued",
                                                                    "mu-2": "queued"}
    finished = ablations.experiments(sample("finished"))
    assert finished["mu-0.8"]["state"] == "success" and finished["mu-2"]["state"] == "failed"


def test_wait_returns_once_every_experiment_finished(ablations, monkeypatch):
    shows = iter([sample("queued"), sample("queued"), sample("finished")])
    calls = []
    monkeypatch.setattr(ablations, "exp_show", lambda: calls.append(1) or next(shows))
    ablations.wait(["mu-0.8", "mu-2"], poll_s=0.0)
    assert len(calls) == 3


def test_wait_asks_again_when_exp_show_fails_for_a_moment(ablations, monkeypatch):
    import subprocess

    answers = [subprocess.CalledProcessError(1, ["dvc"]), sample("queued"), sample("finished")]
    asked = []

    def show():
        answer = answers[len(asked)]
        asked.append(answer)
        if isinstance(answer, Exception):
            raise answer
        return answer

    monkeypatch.setattr(ablations, "exp_show", show)
    ablations.wait(["mu-0.8", "mu-2"], poll_s=0.0)
    assert asked == answers  # it asked again after the failure, and waited for the queue


def test_every_ablation_sets_existing_params_on_the_reduced_profile(ablations):
    params = load_params()
    for name, overrides in ablations.ABLATIONS.items():
        argv = ablations.command(name)
        assert argv[:6] == ["dvc", "exp", "run", "--queue", "-n", name]
        sets = [argv[i + 1] for i, a in enumerate(argv) if a == "-S"]
        keys = [s.split("=", 1)[0] for s in sets]
        assert set(ablations.PROFILE) <= set(keys) and set(overrides) <= set(keys)
        for key in keys:  # -S would silently add a misspelt key
            assert ablations._lookup(params, key) is not None, f"{name}: no param {key}"
        for key, value in overrides.items():
            assert ablations._lookup(params, key) != value, f"{name}: {key} is the default"
    assert "label.gravity=false" in ablations.command("gravity-off")


def test_dry_run_prints_the_queue_and_runs_nothing(ablations, monkeypatch, capsys):
    monkeypatch.setattr(ablations, "_run", lambda *a, **k: pytest.fail("ran a command"))
    assert ablations.main(["--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(ablations.ABLATIONS) + 1 and lines[-1] == "dvc queue start -j 1"
    assert ablations.main(["--dry-run", "--only", "mu-0.3"]) == 0
    (line,) = capsys.readouterr().out.splitlines()
    assert "--temp" in line and "label.mu=0.3" in line


def test_docs_list_each_ablation_command(ablations):
    docs = (REPO_ROOT / "README.md").read_text()
    for name in ablations.ABLATIONS:
        line = shlex.join(ablations.command(name, queue=False))
        assert line in docs, f"README.md lacks: {line}"


def test_wait_only_queues_nothing_and_collects(ablations, monkeypatch, tmp_path):
    waited, ran, written = [], [], []
    monkeypatch.setattr(ablations, "wait", lambda names: waited.append(list(names)))
    monkeypatch.setattr(ablations, "_run", lambda argv, capture=False: ran.append(argv) or "")
    monkeypatch.setattr(ablations, "exp_show", lambda: sample("finished"))
    monkeypatch.setattr(ablations, "write", lambda rows: written.append(rows))
    assert ablations.main(["--wait-only"]) == 0
    assert waited == [list(ablations.ABLATIONS)] and ran == [] and len(written) == 1
