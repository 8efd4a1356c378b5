"""Stage ``evaluate``: the predictor's grasps on the test objects against the analytic best."""

from stablegrasp.errors import run_stage
from stablegrasp.evaluation import Paths, evaluate
from stablegrasp.params import REPO_ROOT, load_params


def main() -> None:
    evaluate(load_params(), Paths.under(REPO_ROOT))


if __name__ == "__main__":
    run_stage(main)
