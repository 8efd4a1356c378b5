# One command per stage; each lists exactly the deps, params and outs it uses.
stages:
  generate:
    cmd: python stages/generate.py
    deps:
      - stages/generate.py
      - src/stablegrasp/__init__.py
      - src/stablegrasp/kernels.py
      - src/stablegrasp/shapes.py
      - src/stablegrasp/sensing.py
      - src/stablegrasp/dataset.py
      - src/stablegrasp/errors.py
      - src/stablegrasp/params.py
      - src/stablegrasp/storage.py
    params:
      - base.seed
      - generate
    outs:
      - data/objects
      - reports/metrics/generate.json:
          cache: false

  keypoints:
    cmd: python stages/keypoints.py
    deps:
      - stages/keypoints.py
      - src/stablegrasp/__init__.py
      - src/stablegrasp/kernels.py
      - src/stablegrasp/keypoints.py
      - src/stablegrasp/layout.py
      - src/stablegrasp/shapes.py
      - src/stablegrasp/plots/dataset.py
      - src/stablegrasp/plots/common.py
      - src/stablegrasp/errors.py
      - src/stablegrasp/params.py
      - src/stablegrasp/storage.py
      - src/stablegrasp/plots/__init__.py
      - data/objects
    params:
      - base.seed
      - keypoints
    outs:
      - data/keypoints
      - reports/metrics/keypoints.json:
          cache: false
      - reports/figures/dataset:
          cache: false

  label:
    cmd: python stages/label.py
    deps:
      - stages/label.py
      - src/stablegrasp/__init__.py
      - src/stablegrasp/kernels.py
      - src/stablegrasp/labelling.py
      - src/stablegrasp/mechanics/__init__.py
      - src/stablegrasp/mechanics/config.py
      - src/stablegrasp/mechanics/contact.py
      - src/stablegrasp/mechanics/directions.py
      - src/stablegrasp/mechanics/domain.py
      - src/stablegrasp/mechanics/stability.py
      - src/stablegrasp/mechanics/torsion.py
      - src/stablegrasp/plots/labels.py
      - src/stablegrasp/errors.py
      - src/stablegrasp/layout.py
      - src/stablegrasp/loader.py
      - src/stablegrasp/sensing.py
      - src/stablegrasp/keypoints.py
      - src/stablegrasp/mechanics/literal.py
      - src/stablegrasp/params.py
      - src/stablegrasp/plots/common.py
      - src/stablegrasp/shapes.py
      - src/stablegrasp/storage.py
      - src/stablegrasp/plots/__init__.py
      - data/objects
      - data/keypoints
    params:
      - label
    outs:
      - data/labels:
          persist: true
      - reports/figures/labels:
          cache: false
      - reports/metrics/label.json:
          cache: false
      - reports/label_times.json:
          cache: false
          persist: true

  pretrain:
    cmd: python stages/pretrain.py
    deps:
      - stages/pretrain.py
      - src/stablegrasp/__init__.py
      - src/stablegrasp/kernels.py
      - src/stablegrasp/model/pretraining.py
      - src/stablegrasp/model/deco.py
      - src/stablegrasp/model/clouds.py
      - src/stablegrasp/model/split.py
      - src/stablegrasp/errors.py
      - src/stablegrasp/layout.py
      - src/stablegrasp/model/l2g.py
      - src/stablegrasp/model/weights.py
      - src/stablegrasp/params.py
      - src/stablegrasp/shapes.py
      - src/stablegrasp/storage.py
      - src/stablegrasp/model/__init__.py
      - data/objects
    params:
      - base.seed
      - pretrain
      - train.cloud_source
      - train.split
      - train.model
      - train.threads
    outs:
      - models/deco_pretrained.pt

  train:
    cmd: python stages/train.py
    deps:
      - stages/train.py
      - src/stablegrasp/__init__.py
      - src/stablegrasp/kernels.py
      - src/stablegrasp/model
      - src/stablegrasp/grasp.py
      - src/stablegrasp/plots/training.py
      - src/stablegrasp/errors.py
      - src/stablegrasp/layout.py
      - src/stablegrasp/params.py
      - src/stablegrasp/plots/common.py
      - src/stablegrasp/shapes.py
      - src/stablegrasp/storage.py
      - src/stablegrasp/plots/__init__.py
      - data/objects
      - data/keypoints
      - data/labels
      - models/deco_pretrained.pt
    params:
      - base
      - train
    outs:
      - models/l2g.pt
      - models/l2g.json
      - models/split.json
      - reports/metrics/train.json:
          cache: false
      - reports/figures/train:
          cache: false

  evaluate:
    cmd: python stages/evaluate.py
    deps:
      - stages/evaluate.py
      - src/stablegrasp/__init__.py
      - src/stablegrasp/kernels.py
      - src/stablegrasp/evaluation.py
      - src/stablegrasp/layout.py
      - src/stablegrasp/loader.py
      - src/stablegrasp/sensing.py
      - src/stablegrasp/inference.py
      - src/stablegrasp/refinement.py
      - src/stablegrasp/surface.py
      - src/stablegrasp/labelling.py
      - src/stablegrasp/model
      - src/stablegrasp/mechanics
      - src/stablegrasp/grasp.py
      - src/stablegrasp/plots/predictor.py
      - src/stablegrasp/plots/common.py
      - src/stablegrasp/errors.py
      - src/stablegrasp/keypoints.py
      - src/stablegrasp/params.py
      - src/stablegrasp/plots/labels.py
      - src/stablegrasp/shapes.py
      - src/stablegrasp/storage.py
      - src/stablegrasp/plots/__init__.py
      - src/stablegrasp/sim/__init__.py
      - src/stablegrasp/sim/inputs.py
      - models/l2g.pt
      - models/l2g.json
      - models/split.json
      - data/objects
      - data/keypoints
      - data/labels
    params:
      - base.seed
      - evaluate
      - predict
      - generate.density
      - label.mu
      - label.torsion_k
      - label.torsion_alpha
      - label.n_max
      - label.f_ref
      - label.torque_length
      - label.gravity
      - label.g
      - label.n_directions
      - train.cloud_source
      - train.positive_ratio
    outs:
      - reports/metrics/predictor.json:
          cache: false
      - reports/figures/predictor:
          cache: false

  simulate:
    cmd: python stages/simulate.py
    deps:
      - stages/simulate.py
      - src/stablegrasp/__init__.py
      - src/stablegrasp/kernels.py
      - src/stablegrasp/sim
      - src/stablegrasp/layout.py
      - src/stablegrasp/loader.py
      - src/stablegrasp/sensing.py
      - src/stablegrasp/plots/sim.py
      - src/stablegrasp/plots/common.py
      - src/stablegrasp/mechanics
      - src/stablegrasp/inference.py
      - src/stablegrasp/refinement.py
      - src/stablegrasp/surface.py
      - src/stablegrasp/labelling.py
      - src/stablegrasp/model
      - src/stablegrasp/grasp.py
      - src/stablegrasp/shapes.py
      - src/stablegrasp/errors.py
      - src/stablegrasp/keypoints.py
      - src/stablegrasp/params.py
      - src/stablegrasp/plots/labels.py
      - src/stablegrasp/storage.py
      - src/stablegrasp/plots/__init__.py
      - models
      - data/objects
      - data/keypoints
      - data/labels
    params:
      - base.seed
      - simulate
      - predict
      - generate.density
      - label.mu
      - label.torsion_k
      - label.torsion_alpha
      - label.n_max
      - label.f_ref
      - label.torque_length
      - label.gravity
      - label.g
      - label.n_directions
      - train.cloud_source
    outs:
      - reports/metrics/simulate.json:
          cache: false
      - reports/figures/simulate:
          cache: false

  speed:
    cmd: python stages/speed.py
    deps:
      - stages/speed.py
      - src/stablegrasp/__init__.py
      - src/stablegrasp/kernels.py
      - src/stablegrasp/speed.py
      - src/stablegrasp/mechanics
      - src/stablegrasp/errors.py
      - src/stablegrasp/layout.py
      - src/stablegrasp/params.py
      - src/stablegrasp/shapes.py
      - src/stablegrasp/storage.py
      - data/objects
      - data/keypoints
    params:
      - base.seed
      - label.mu
      - label.torsion_k
      - label.torsion_alpha
      - label.n_max
      - label.f_ref
      - label.torque_length
      - label.gravity
      - label.g
      - label.n_directions
      - speed
    outs:
      - reports/metrics/speed.json:
          cache: false

  report:
    cmd: python stages/report.py
    deps:
      - stages/report.py
      - src/stablegrasp/__init__.py
      - src/stablegrasp/kernels.py
      - src/stablegrasp/report.py
      - src/stablegrasp/sim/__init__.py
      - src/stablegrasp/shapes.py
      - src/stablegrasp/errors.py
      - src/stablegrasp/params.py
      - src/stablegrasp/storage.py
      - reports/metrics/generate.json
      - reports/metrics/keypoints.json
      - reports/metrics/label.json
      - reports/metrics/train.json
      - reports/metrics/predictor.json
      - reports/metrics/simulate.json
      - reports/metrics/speed.json
      - reports/figures/dataset
      - reports/figures/labels
      - reports/figures/train
      - reports/figures/predictor
      - reports/figures/simulate
      - reports/ablations.json
    params:
      - params.yaml:
    outs:
      - reports/report.md:
          cache: false
      - reports/metrics.json:
          cache: false

metrics:
  - reports/metrics/generate.json
  - reports/metrics/keypoints.json
  - reports/metrics/label.json
  - reports/metrics/train.json
  - reports/metrics/predictor.json
  - reports/metrics/simulate.json
  - reports/metrics/speed.json

plots:
  - reports/figures/train/history.json:
      x: epoch
      y: [train/loss, val/loss]
  - reports/figures/train/curves.png
  - reports/figures/predictor/objects.csv:
      template: bar_horizontal
      x: stability_ratio
      y: object
  - reports/figures/predictor/stability_ratio.png
  - reports/figures/predictor/examples.png
