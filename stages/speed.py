"""Stage ``speed``: the analytic search per scene, fast traversal against the paper's method."""

from stablegrasp.errors import run_stage
from stablegrasp.mechanics import StabilityConfig
from stablegrasp.params import REPO_ROOT, load_params
from stablegrasp.speed import measure
from stablegrasp.storage import save_json


def main() -> None:
    params = load_params()
    save_json(REPO_ROOT / "reports/metrics/speed.json",
              measure(REPO_ROOT / "data/objects", REPO_ROOT / "data/keypoints",
                      StabilityConfig.from_params(params["label"]), params["speed"]["source"],
                      params["speed"]["literal_pairs"], params["base"]["seed"]))


if __name__ == "__main__":
    run_stage(main)
