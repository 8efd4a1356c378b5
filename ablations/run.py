"""The ablation queue of issue 6: each ablation one ``dvc exp run -S key=value ...``, all run on
one reduced profile, their params and metrics collected into ``reports/ablations.json``.

The reduced profile (:data:`PROFILE`, passed with ``-S`` to every experiment, so the baseline
is reduced too and the comparison is fair): 10 objects per shape instead of 100 (60 objects, 120
clouds), one simulated test object per shape and 10 validity grasps instead of 8 and 30; the
label, network and training settings stay the paper's. Labelling measured 1.8 s a cloud at 50
keypoints and 5.4 s at 100 on one core of this machine, so a relabelling experiment takes a few
minutes on 2 workers, and the nine experiments fit in an afternoon (an estimate: the whole
pipeline was not timed end to end at this profile). Stages an experiment does not change come
from DVC's run cache.

Usage (from the repository root, the pipeline committed)::

    python ablations/run.py              # queue all, `dvc queue start`, wait, collect
    python ablations/run.py --dry-run    # print the commands only
    python ablations/run.py --only mu-0.3            # run one now (dvc exp run --temp)
    python ablations/run.py --collect-only           # only rewrite reports/ablations.json
    python ablations/run.py --wait-only              # wait for the queued ones, then collect

``reports/ablations.json`` is a list of ``{"name", "params": {key: value}, "metrics": {file:
figures}}`` in the order of :data:`ABLATIONS`, ``params`` the keys the ablation sets as the
experiment recorded them, ``metrics`` every metrics file of the experiment (``state`` and
``error`` too where it did not succeed).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

from stablegrasp.storage import save_json

REPO_ROOT = Path(__file__).resolve().parents[1]
OUTPUT = REPO_ROOT / "reports" / "ablations.json"
#: The reduced profile every ablation runs on (``-S`` overrides of params.yaml).
PROFILE: dict[str, Any] = {
    "generate.objects_per_shape": 10,
    "simulate.objects_per_shape": 1,
    "simulate.validity_grasps": 10,
}
#: Each ablation: its name (a DVC experiment name) and what it changes against the defaults.
#: The defaults themselves (object_radius, gravity on, 50 keypoints, stitched clouds, DeCo
#: from scratch, mu 0.5, cone friction on) are the ``baseline``.
ABLATIONS: dict[str, dict[str, Any]] = {
    "baseline": {},
    "torque-grasp-span": {"label.torque_length": "grasp_span"},
    "gravity-off": {"label.gravity": False},
    "keypoints-100": {"keypoints.count": 100},
    "clouds-sampled": {"train.cloud_source": "sampled"},
    "deco-pretrained": {"train.pretrained": True},
    "mu-0.3": {"label.mu": 0.3},
    "mu-0.8": {"label.mu": 0.8},
    "cone-friction-off": {"simulate.cone_friction": False},
}
#: Metrics files left out of the collection: the report's merge of the per-stage files.
SKIP_METRICS = ("reports/metrics.json",)
#: Executor states of a finished experiment in ``dvc exp show --json``.
FINISHED = ("success", "failed")
#: Seconds between two looks at the queue.
POLL_S = 30.0

log = logging.getLogger("ablations")


def _value(value: Any) -> str:
    """A params value as ``-S`` wants it (YAML: true/false, numbers, bare strings)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def command(name: str, queue: bool = True) -> list[str]:
    """The ``dvc exp run`` of ablation ``name`` on the reduced profile: queued, or run now in a
    temporary copy (``--temp``, leaving the workspace's params.yaml alone)."""
    overrides = {**PROFILE, **ABLATIONS[name]}
    argv = ["dvc", "exp", "run", "--queue" if queue else "--temp", "-n", name]
    for key, value in overrides.items():
        argv += ["-S", f"{key}={_value(value)}"]
    return argv


def _lookup(tree: Mapping[str, Any], dotted: str) -> Any:
    node: Any = tree
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def experiments(show: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The experiments of ``dvc exp show --json`` output by name: ``{"state", "params" (the
    whole params.yaml), "metrics" ({file: figures}), "error", "commit" (the code it ran on)}``."""
    found: dict[str, dict[str, Any]] = {}
    for commit in show:
        for exp in commit.get("experiments") or []:
            for rev in exp.get("revs") or []:
                data = rev.get("data") or {}
                params = (data.get("params") or {}).get("params.yaml", {}).get("data", {})
                metrics = {path: entry["data"] for path, entry in
                           (data.get("metrics") or {}).items()
                           if "data" in entry and path not in SKIP_METRICS}
                state = (exp.get("executor") or {}).get("state") or "success"
                # dvc lists the newest commit first: keep the newest run of a name.
                found.setdefault(rev.get("name") or exp.get("name"), {
                    "state": state, "params": params, "metrics": metrics,
                    "error": (rev.get("error") or {}).get("msg"), "commit": commit.get("rev")})
    return found


def collect(show: list[dict[str, Any]], ablations: Mapping[str, Mapping[str, Any]] = ABLATIONS,
            profile: Mapping[str, Any] = PROFILE) -> list[dict[str, Any]]:
    """The rows of ``reports/ablations.json`` from ``dvc exp show --json`` output ``show``."""
    found = experiments(show)
    rows = []
    for name, overrides in ablations.items():
        exp = found.get(name)
        if exp is None:
            rows.append({"name": name, "params": dict(overrides), "metrics": {},
                         "state": "missing"})
            continue
        row = {"name": name,
               "params": {key: _lookup(exp["params"], key) for key in {**profile, **overrides}},
               "metrics": exp["metrics"], "commit": exp.get("commit")}
        if exp["state"] != "success" or exp["error"]:
            row.update(state=exp["state"], error=exp["error"])
        rows.append(row)
    return rows


def _run(argv: list[str], capture: bool = False) -> str:
    """Run ``argv`` in the repository with this interpreter's bin first on PATH (its ``dvc``,
    and the ``python`` of the stages the queue's workers run)."""
    log.info("$ %s", shlex.join(argv))
    env = {**os.environ, "PATH": os.pathsep.join([str(Path(sys.executable).parent),
                                                  os.environ.get("PATH", "")])}
    done = subprocess.run(argv, cwd=REPO_ROOT, check=True, text=True, env=env,
                          stdout=subprocess.PIPE if capture else None)
    return done.stdout if capture else ""


def exp_show() -> list[dict[str, Any]]:
    """``dvc exp show --json`` of this repository, parsed."""
    # Every commit's experiments: an ablation run on an earlier commit still counts.
    return json.loads(_run(["dvc", "exp", "show", "--all-commits", "--json", "--no-pager"],
                           capture=True))


def wait(names: Iterable[str], poll_s: float = POLL_S) -> None:
    """Block until every experiment of ``names`` has finished (success or failure)."""
    names = list(names)
    while True:
        try:
            found = experiments(exp_show())
        except subprocess.CalledProcessError as exc:
            # A queue worker setting up its temporary copy makes `dvc exp show` fail for a
            # moment ("directory ... .dvc does not exist"): ask again at the next poll.
            log.warning("dvc exp show failed (%s); asking again", exc.returncode)
            time.sleep(poll_s)
            continue
        pending = [n for n in names if found.get(n, {}).get("state") not in FINISHED]
        if not pending:
            return
        log.info("waiting for %s", ", ".join(pending))
        time.sleep(poll_s)


def write(rows: list[dict[str, Any]], path: Path = OUTPUT) -> None:
    save_json(path, rows)
    log.info("wrote %s (%d ablations)", path, len(rows))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dry-run", action="store_true", help="print the commands only")
    parser.add_argument("--only", choices=sorted(ABLATIONS), help="run this one now (in a temporary copy)")
    parser.add_argument("--collect-only", action="store_true",
                        help="only collect the finished experiments into reports/ablations.json")
    parser.add_argument("--wait-only", action="store_true",
                        help="wait for the ablations already queued to finish, then collect")
    parser.add_argument("--jobs", type=int, default=1, help="queue workers (default 1)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    names = [args.only] if args.only else list(ABLATIONS)
    queue = args.only is None
    runs = [command(name, queue=queue) for name in names]
    if queue:
        runs.append(["dvc", "queue", "start", "-j", str(args.jobs)])
    if args.dry_run:
        print("\n".join(shlex.join(r) for r in runs))
        return 0
    if args.wait_only:
        wait(names)
    elif not args.collect_only:
        stale = sorted(set(names) & set(experiments(exp_show())))
        if stale:  # an experiment's name is taken until the old one is removed
            _run(["dvc", "exp", "remove", *stale])
        for run in runs:
            _run(run)
        if queue:
            wait(names)
    write(collect(exp_show()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
