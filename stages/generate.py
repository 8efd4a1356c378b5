"""Stage generate: the objects, their meshes, physics and dense clouds (``data/objects/``)."""

from stablegrasp.dataset import generate_dataset
from stablegrasp.errors import run_stage
from stablegrasp.params import REPO_ROOT, load_params


def main() -> None:
    params = load_params()
    generate_dataset(REPO_ROOT / "data" / "objects", params["generate"], params["base"]["seed"],
                     metrics_path=REPO_ROOT / "reports" / "metrics" / "generate.json")


if __name__ == "__main__":
    run_stage(main)
