"""LiDAR odometry on learned registration: data, front end, metrics and the run loop."""
