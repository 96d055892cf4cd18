# RIENet as in the paper's KITTI setting (AAAI 2022).
preset: paper
k: 32
conv_channels: [32, 32, 64, 128]
emb_dims: 512
k2: 8
alpha: 0.5
refine_matching: true
inlier_module: graph
kernel_size: 3
edge_channels: [16, 32]
attention_channels: 16
weight_hidden: 8
n_iters: 3
n_iters_with_init: 3
reextract_features: true
num_points: 2048
voxel_size: 0.3
coord_scale: 1.0
top_k_inliers: 1024
huber_beta: 0.0009
gamma: 1.0
theta: 1.0
inlier_threshold: 0.5
feature_reuse_max_deg: 2.0  # first iteration reuses the source's cached features up to this guess rotation
covariance_model: point_to_plane
sigma_floor: 0.005773502691896258
device: auto
keep_freed_memory: true
seed: 0
