"""Stage keypoints: the grasp feature points of every cloud, and the dataset's contact sheet."""

from stablegrasp.errors import run_stage
from stablegrasp.keypoints import keypoints_dataset
from stablegrasp.params import REPO_ROOT, load_params
from stablegrasp.plots.dataset import contact_sheet


def main() -> None:
    params = load_params()
    objects, keypoints = REPO_ROOT / "data" / "objects", REPO_ROOT / "data" / "keypoints"
    keypoints_dataset(objects, keypoints, params["keypoints"], params["base"]["seed"],
                      metrics_path=REPO_ROOT / "reports" / "metrics" / "keypoints.json")
    contact_sheet(objects, keypoints, REPO_ROOT / "reports" / "figures" / "dataset"
                  / "contact_sheet.png")


if __name__ == "__main__":
    run_stage(main)
