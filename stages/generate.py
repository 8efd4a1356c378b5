"""Stage generate: the objects, their meshes, physics and dense clouds (``data/objects/``)."""

from stablegrasp.dataset import generate_dataset
from stablegrasp.params import REPO_ROOT, load_params

if __name__ == "__main__":
    params = load_params()
    generate_dataset(REPO_ROOT / "data" / "objects", params["generate"], params["base"]["seed"],
                     metrics_path=REPO_ROOT / "reports" / "metrics" / "generate.json")
