"""Stage ``simulate``: critical ball masses in pybullet (four grasps, validity of S, Fig. 10)."""

from stablegrasp.errors import run_stage
from stablegrasp.params import REPO_ROOT, load_params
from stablegrasp.sim.experiments import Paths, simulate


def main() -> None:
    simulate(load_params(), Paths.under(REPO_ROOT))


if __name__ == "__main__":
    run_stage(main)
