"""Stage ``pretrain``: DeCo's pretext tasks (denoising, contrast) on the training clouds."""

from stablegrasp.errors import run_stage
from stablegrasp.model.pretraining import pretrain
from stablegrasp.params import load_params


def main() -> None:
    pretrain(load_params())


if __name__ == "__main__":
    run_stage(main)
