# The default pipeline on a sparse 16-beam sensor (a VLP-16-like ring count): odometry drifts
# by metres over the 1 km synthetic town, so loop closure has something to correct.
# tools/run_sequence.py synthetic/town16 --config configs/sparse16.yaml
data:
  synthetic:
    beams: 16
    azimuth_steps: 1000
