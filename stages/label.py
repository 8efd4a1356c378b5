"""Stage ``label``: S, epsilon and force closure of every keypoint pair of every object."""

from stablegrasp.errors import run_stage
from stablegrasp.labelling import label_dataset
from stablegrasp.params import REPO_ROOT, load_params


def main() -> None:
    label_dataset(REPO_ROOT / "data/objects", REPO_ROOT / "data/keypoints",
                  REPO_ROOT / "data/labels", REPO_ROOT / "reports/metrics/label.json",
                  REPO_ROOT / "reports/figures/labels", load_params()["label"],
                  times_path=REPO_ROOT / "reports/label_times.json")


if __name__ == "__main__":
    run_stage(main)
