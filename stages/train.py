"""Stage ``train``: L2G on the labelled training objects, tracked in MLflow, exported to models/."""

from stablegrasp.errors import run_stage
from stablegrasp.model.training import train
from stablegrasp.params import load_params


def main() -> None:
    train(load_params())


if __name__ == "__main__":
    run_stage(main)
