# The default pipeline: RIENet (fast preset) + kiss-icp refinement + GTSAM pose graph + loop closure.
# Every key is optional; see odom/config.py for the full schema. The resolved config is
# written to config.yaml in every results folder.
odometry:
  method: rienet
  refine: true
registration:
  preset: fast
