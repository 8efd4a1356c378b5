"""Stage ``evaluate``: the predictor's grasps on the test objects against the analytic best."""

import logging

from stablegrasp.evaluation import Paths, evaluate
from stablegrasp.params import REPO_ROOT, load_params

if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    evaluate(load_params(), Paths.under(REPO_ROOT))
