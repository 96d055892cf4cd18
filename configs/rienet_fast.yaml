# RIENet for real-time odometry on CPU: the same method on a lighter network.
# Static xyz kNN graph (as in the paper), smaller DGCNN, fewer iterations with an initial guess.
preset: fast
k: 16
conv_channels: [16, 16, 32, 64]
emb_dims: 96
k2: 8
alpha: 0.5
refine_matching: true
inlier_module: graph
kernel_size: 3
edge_channels: [16, 32]
attention_channels: 16
weight_hidden: 8
n_iters: 2
n_iters_with_init: 1
reextract_features: true
num_points: 2048
voxel_size: 0.3
# centroid (open3d's grid, ~3.7 ms per KITTI scan), as the weights were trained. kiss-icp's
# first-point voxels take ~3 ms but, with these weights, raised the gap-1 translation error on
# KITTI 01 (MODEL_CARD.md); a 300-step fine-tune on them did not recover it.
voxel_method: centroid
coord_scale: 1.0
top_k_inliers: 1024
huber_beta: 0.0009
gamma: 1.0
theta: 1.0
inlier_threshold: 0.5
feature_reuse_max_deg: 10.0  # first iteration reuses the source's cached features up to this guess rotation (MODEL_CARD.md)
covariance_model: point_to_plane
sigma_floor: 0.005773502691896258
device: auto
keep_freed_memory: true
seed: 0
