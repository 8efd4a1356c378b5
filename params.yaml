# Every random choice in the pipeline derives from base.seed (see stablegrasp.params.rng).
base:
  seed: 20240611

generate:
  objects_per_shape: 100
  points: 2000                 # points per dense cloud (the paper's 3 x n, n = 2000)
  density: 700.0               # kg/m^3, uniform (hard wood / dense plastic)
  # Size ranges in metres, drawn uniformly. Every object keeps a horizontal width the
  # Franka Panda hand can close on (opening at most 0.08 m).
  sizes:
    sphere: {radius: [0.015, 0.038]}
    cylinder: {radius: [0.015, 0.038], height: [0.04, 0.12]}
    triangular_prism: {side: [0.03, 0.08], height: [0.04, 0.12]}
    rectangular_prism: {lx: [0.02, 0.075], ly: [0.02, 0.075], lz: [0.03, 0.12]}
    octagonal_prism: {radius: [0.015, 0.04], height: [0.04, 0.12]}
    two_hemispheres: {radius_large: [0.025, 0.038], radius_ratio: [0.45, 0.8]}
  mesh:
    sphere_subdivisions: 4
    sections: 64               # facets around a cylinder or a hemisphere's rim
  cameras:
    count: 4
    width: 160
    height: 120
    fov_deg: 45.0              # horizontal field of view
    distance: 0.35             # m from the object's centre
    elevation_deg: 35.0        # above the horizon, looking down at the object
  noise:                       # axial depth noise, sigma(z) = base + quadratic * z^2 (m)
    base: 0.0002
    quadratic: 0.002
  table_clearance: 0.002       # m: stitched points below this height are the table
  voxel_size: 0.0015           # m
  normal_neighbours: 20

keypoints:
  count: 50
  method: feature_fps          # feature_fps | fps | random
  normal_weight: 0.5           # feature_fps: weight of the normal against position

label:
  mu: 0.5
  torsion_k: 1.0e4
  torsion_alpha: 2.0
  n_max: 20.0
  f_ref: 5.0
  torque_length: object_radius # object_radius | grasp_span | a number in metres
  gravity: true
  g: 9.81
  n_directions: 2000
  n_jobs: 2
  backend: loky                # loky | dask
  scheduler: ""                # dask scheduler address; empty: a local cluster

pretrain:
  epochs: 4
  batch_size: 8
  lr: 1.0e-3
  noise_sigma: 0.02
  temperature: 0.1

train:
  cloud_source: stitched       # stitched | sampled
  pretrained: true
  split: {train: 0.7, val: 0.1, test: 0.2}
  positive_ratio: 0.9          # positives: S / S_max at least this
  negative_ratio: 0.5          # negatives: S / S_max below this (or S = 0)
  augment: {rotate_z: true, jitter: 0.001}
  batch_size: 4
  lr: 1.0e-4
  weight_decay: 1.0e-4
  lr_step_epochs: 100
  max_epochs: 6
  accelerator: cpu
  devices: 1
  num_nodes: 1
  strategy: auto
  num_workers: 0
  mlflow_uri: sqlite:///mlflow.db
  experiment: stablegrasp
  registered_model: stablegrasp-l2g

evaluate:
  top: 1
  success_threshold: 0.9

simulate:
  objects_per_shape: 2
  mass_bounds: [0.0, 5.0]
  tolerance: 0.05
  n_jobs: 2

report: {}
