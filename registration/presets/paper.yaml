# The paper's KITTI setting: RIENetConfig's defaults (k 32, channels 32-32-64-128, 512-dim
# embedding, 3 iterations, 0.3 m voxels, 2048 points).
preset: paper
