"""Stage ``pretrain``: DeCo's pretext tasks (denoising, contrast) on the training clouds."""

import logging

from stablegrasp.model.pretraining import pretrain
from stablegrasp.params import load_params

if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    pretrain(load_params())
