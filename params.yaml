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
    width: 240                 # ~0.9 mm pixels at 0.35 m: the smallest sphere keeps > 2000 voxels
    height: 180
    fov_deg: 35.0              # horizontal; the largest object (radius 0.08 m) fits the 4:3 frame
    distance: 0.35             # m from the object's centre
    elevation_deg: 35.0        # above the horizon, looking down at the object
  noise:                       # axial depth noise, sigma(z) = base + quadratic * z^2 (m)
    base: 0.0002
    quadratic: 0.002
  table_clearance: 0.002       # m: stitched points below this height are the table
  voxel_size: 0.001            # m
  normal_neighbours: 20
  n_jobs: 2                    # parallel workers (the output does not depend on it)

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

pretrain:                      # DeCo's pretext tasks on the training clouds (train.model's encoder)
  epochs: 1
  batch_size: 8
  lr: 1.0e-3
  noise_sigma: 0.02            # denoising: Gaussian noise in the normalised frame
  temperature: 0.1             # contrast: NT-Xent temperature
  crop: 0.2                    # contrast: fraction of points removed nearest a random viewpoint
  scale: [0.8, 1.2]            # contrast: random scaling of a view
  max_objects: 0               # 0: every training object

train:
  cloud_source: stitched       # stitched | sampled
  pretrained: false            # true: start the encoder from the pretrain stage's weights
  split: {train: 0.7, val: 0.1, test: 0.2}
  positive_ratio: 0.9          # positives: S / S_max at least this
  negative_ratio: 0.5          # negatives: S / S_max below this (or S = 0)
  negatives: 64                # negatives kept per object (a seeded sample)
  contact_radius: 0.005        # m: cloud points this close to a positive's contact are the sampler's target
  classifier_grasps: 32        # ground-truth grasps the classifier sees per object and step (half positive)
  augment: {rotate_z: true, jitter: 0.001}
  # The paper's settings are batch 4, Adam, lr 1e-4, weight decay 1e-4, 500 epochs, halving every
  # 100 (lr: 1.0e-4, lr_step_epochs: 100, max_epochs: 500); the defaults take a 10x higher rate,
  # halved every 4 epochs, so that training fits the 20-minute CPU budget.
  batch_size: 4
  lr: 1.0e-3
  weight_decay: 1.0e-4
  lr_step_epochs: 4
  lr_gamma: 0.5
  max_epochs: 10
  loss_weights: {simplification: 10.0, projection: 1.0, prediction: 1.0, classification: 1.0}
  rotation_weight: 0.1         # prediction loss: weight of the rotation angle against the centre error
  match_radius: 0.006          # m: the classifier also learns on predicted grasps this close to a positive; 0: L2G's GT only
  model:                       # kwargs of stablegrasp.model.L2G (see l2g.py and deco.py)
    feature_dim: 128
    candidates: 50
    neighbours: 20
    projection_neighbours: 10
    initial_temperature: 0.1
    sampler_hidden: [256, 256, 256]
    local_widths: [33, 66, 99]
    local_blocks: 2
    local_k: 8
    local_rank: 33
    global_widths: [64, 64, 128, 256]
    global_k: 16
    global_dim: 1024
    graph: static              # static: one xyz k-NN graph for every layer | dynamic: DGCNN's
    global_points: 512         # points the global branch sees (evenly strided); 0: all
  threads: 0                   # torch threads; 0: every core
  accelerator: cpu
  devices: 1
  num_nodes: 1
  strategy: auto
  num_workers: 0
  mlflow_uri: sqlite:///mlflow.db
  mlflow_artifacts: mlartifacts
  experiment: stablegrasp
  registered_model: stablegrasp-l2g

predict:                       # the physics check of the network's candidates (stablegrasp.refinement)
  refine: true                 # false: the network's own order (its classifier's score)
  network_candidates: true     # false: check the centroid lines alone (evaluate scores both anyway)
  edge_tolerance: 0.002        # m: a contact this close to a sharp edge is on it (stablegrasp.surface), on
                               # clouds here and on meshes in evaluate and simulate; the stitched cloud
                               # rounds an edge by about a voxel's diagonal (1.7 mm)
  antipodes: true              # also close on the line along each c1's normal (and an edge's other side)
  centroid_lines: 12           # also close on this many horizontal lines through the centre of mass (0: none)
  ray_radius: 0.004            # m: a pad's reach about the line it closes on (cloud points this close to it)
  pad_depth: 0.001             # m: a pad pressed this far in touches a patch; the contact is its centre point
  check_pairs: 12              # the most nearly antipodal network pairs that get S (the centroid pairs all do)
  coarse_directions: 24        # directions of label's set that score every candidate
  normal_neighbours: 20        # cloud points of each contact's plane fit
  search_pairs: 1              # best candidates the local search starts from
  search_steps: 2              # climbing steps at most
  search_step: 0.003           # m along the surface per move
  search_moves: 6              # tangent directions per contact and step
  final_pairs: 3               # best pairs scored on final_directions
  final_directions: 256        # (at most label.n_directions)
  max_width: 0.076             # m: the widest pair kept, as the hand must close on it: the Panda opens
                               # 80 mm, less the 4 mm the simulation keeps for the pads (sim.robot.MAX_WIDTH)

evaluate:
  top: 1                       # top grasps per object the rule success counts
  success_threshold: 0.9       # success@0.9: stability ratio at least this
  reference_pairs: 5           # the labels' best pairs re-scored on the mesh; the reference is their max
  rule_distance: 0.025         # m: L2G's rule, grasp centres this close ...
  rule_angle_deg: 30.0         # ... and grasp axes within this angle

simulate:
  # The knock experiment (stablegrasp.sim; every rule in its module docstrings, fixed before results).
  # Sized to the 10-minute budget on the slowest 2-core machine seen, a Xeon: 8 min 43 s to
  # 9 min 26 s there (README, "The 10-minute budget"); 40 validity grasps with the literal
  # measure took 11 to 14 minutes there, 5 to 7 on an EPYC (4 at these defaults).
  objects_per_shape: 8         # test objects per shape for the four grasps (medians over them)
  validity_grasps: 30          # keypoint pairs per shape (the issue's least), spread over the quantiles of S ...
  validity_objects: 1          # ... of this many of its objects (rho within each, pooled: S compares within one)
  zero_grasps: 10              # pairs per shape the labels score S = 0 (the model: cannot hold), at random, on those objects
  literal_measure: false       # also the paper's literal measure of the validity pairs (a 6-D hull each: +2 to 3 min)
  approach_angles: 7           # the fan tried (from straight above outwards) until a grasp is feasible
  mass_bounds: [0.0, 2.0]      # kg, bisection bracket of the ball's mass
  tolerance: 0.02              # kg
  repeats: 1                   # bisections per grasp: with more, the contacts move by jitter_um in all but
                               # the first, and every figure takes each grasp's median run (README,
                               # "The measurement's precision"; 5 took 11 min on an EPYC, 1 takes about 3)
  jitter_um: 1.0               # micrometres (at most 1000)
  n_jobs: 2
  time_step: 0.004166666666666667   # s (1/240)
  robot_offset: [-0.5, 0.0]    # m, the Panda's base from the object's centre of mass
  carry_height: 0.3            # m, P: the grasp centre this high above the object's start
  approach_distance: 0.06      # m, pre-grasp back along the approach axis
  retreat_step: 0.0025         # m, backing off along the approach when the palm or arm would touch
  max_retreat: 0.02            # m
  approach_time: 0.3           # s
  close_time: 0.4              # s
  carry_time: 1.0              # s
  settle_time: 0.3             # s
  ball_radius: 0.015           # m
  drop_height: 0.04            # m, the ball starts at rest this high above the flat run
  incline_deg: 20.0
  run_length: 0.04             # m, flat run before P
  ramp_gap: 0.005              # m, run end to the object's farthest point along the path
  aim_along_axis: 0.005        # m, aim point from the centroid along the grasp axis ...
  aim_below: 0.01              # m, ... and below the grasp line
  knock_side: away             # the ball comes from the side away from the palm (vertical approach: the robot); near: the mirror
  roll_timeout: 1.5            # s, no contact by then: not impacted
  observe_time: 0.5            # s after the impact
  slip_tolerance: 0.01         # m, object's displacement in the hand frame
  turn_tolerance_deg: 10.0     # object's rotation in the hand frame
  cone_friction: true          # pybullet enableConeFriction (see stablegrasp.sim.scene: off unlocks light objects, ignores k)

speed:                         # the analytic search per scene: fast traversal against the paper's method
  source: stitched
  literal_pairs: 4             # pairs of each object timed with the literal method, scaled to all pairs
