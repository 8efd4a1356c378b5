"""Stage ``train``: L2G on the labelled training objects, tracked in MLflow, exported to models/."""

import logging

from stablegrasp.model.training import train
from stablegrasp.params import load_params

if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    train(load_params())
