# RIENet for real-time odometry on CPU: the same method on a lighter network. Only what differs
# from RIENetConfig's defaults (the paper's KITTI setting) is listed.
# Static xyz kNN graph (as in the paper), smaller DGCNN, fewer iterations with an initial guess.
preset: fast
k: 16
conv_channels: [16, 16, 32, 64]
emb_dims: 96
n_iters: 2
n_iters_with_init: 1
feature_reuse_max_deg: 10.0  # first iteration reuses the source's cached features up to this guess rotation (MODEL_CARD.md)
