# The fast preset's method on a wider network: DGCNN channels 32-32-64-128 and a 192-dim embedding
# (64,049 parameters against 18,241), trained by the pack recipe (registration/weights/MODEL_CARD.md,
# "A wider net"). Its weights were chosen for the consensus over the matches from no guess, which
# this preset sets; with a guess (guided odometry) the weighted SVD runs as in every preset.
preset: wide
k: 16
conv_channels: [32, 32, 64, 128]
emb_dims: 192
n_iters: 2
n_iters_with_init: 1
feature_reuse_max_deg: 10.0  # as the fast preset (MODEL_CARD.md)
global_estimator: ransac
