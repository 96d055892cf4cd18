# Unsupervised RIENet training, fast preset (tools/train_rienet.py --config fast).
# The KITTI 01 sample in ../shared/data/kitti is the EVALUATION set: never train or validate on it.
model: fast
overrides:
  huber_beta: 0.0225  # m^2 = (voxel / 2)^2; the paper's 0.0009 was for unit-normalised clouds
sources:
  - {spec: ../shared/data/kitti-raw-2011_09_26/velodyne, weight: 5.0}  # 78 real unlabelled scans
  - {spec: synthetic/train-a, synthetic_seed: 11, synthetic_length_m: 350}
  - {spec: synthetic/train-b, synthetic_seed: 12, synthetic_length_m: 350}
  - {spec: synthetic/train-c, synthetic_seed: 13, synthetic_length_m: 300}
  - {spec: synthetic/train-d, synthetic_seed: 14, synthetic_length_m: 300}
  - {spec: synthetic/train-e, synthetic_seed: 15, synthetic_length_m: 300}
validation:
  sources:
    - {spec: synthetic/val-a, synthetic_seed: 101, synthetic_length_m: 250}  # held-out seed, GT for metrics only
  gaps: [10, 1]
  pairs_per_gap: 8
  every_steps: 50
min_gap: 1
max_gap: 10
augment: {yaw_deg: 15.0, tilt_deg: 2.0, translation_m: 0.0}
batch_size: 2
lr: 0.001
weight_decay: 0.0001
schedule: step
lr_milestones: [650]
lr_gamma: 0.1
grad_clip: 10.0
max_steps: 100000
max_minutes: 48
checkpoint_every: 50
keep_steps: [300]
out_dir: runs/train_fast
device: cpu
num_threads: 1
seed: 0
