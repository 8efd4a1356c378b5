# One command per stage; each lists exactly the deps, params and outs it uses.
stages:
  generate:
    cmd: python stages/generate.py
    deps:
      - stages/generate.py
      - src/stablegrasp/shapes.py
      - src/stablegrasp/sensing.py
      - src/stablegrasp/dataset.py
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
      - src/stablegrasp/keypoints.py
      - data/objects
    params:
      - base.seed
      - keypoints
    outs:
      - data/keypoints
      - reports/figures/dataset:
          cache: false

  label:
    cmd: python stages/label.py
    deps:
      - stages/label.py
      - src/stablegrasp/labelling.py
      - src/stablegrasp/mechanics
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

metrics:
  - reports/metrics/generate.json
  - reports/metrics/label.json
