# Opt-ins and ablations, each commented out. Every key here differs from the default in the
# pydantic models (odom/config.py, mapping/config.py, registration/config.py, odom/visualize.py);
# copy the lines you want, without their leading "#| ", into your own YAML:
#   tools/run_sequence.py kitti/08 --config my.yaml
# The resolved config of every run is written to <results>/config.yaml.
# docs/decisions.md gives the evidence behind each default.
#
#| data:
#|   synthetic:
#|     sweep_distortion: true          # synthetic scans taken during a sweep, with per-point times
#| odometry:
#|   interval_aware_prediction: false  # kiss-icp's per-scan motion model across dropped frames
#|   guided_candidates: null           # dense matching over all 2048 target points
#|   rienet_schedule: every_frame      # RIENet on every frame, not only on re-initialisations and keyframes
#|   refine: false                     # no kiss-icp refinement (what --method rienet-only sets)
#|   kiss_icp:
#|     deskew: false                   # no deskewing of scans with per-point times
#|   keyframes:
#|     enabled: false                  # no keyframes: no frame-to-keyframe factors, no loop closure
#|     match_every: 1                  # a frame-to-keyframe match on every frame
#|   fallback:
#|     better_fit_ratio: null          # accept RIENet's estimate without the fit check
#|     seed_icp_beyond_thresholds: null  # every accepted RIENet estimate seeds ICP
#|     icp_beyond_bounds_fit_ratio: null # ICP beyond the motion model's bounds always rejected
#|     bounds_period_s: null           # the same bounds at every sensor rate
#|   reinit:
#|     enabled: false                  # never re-initialise from no guess
#|     global_fit_m: null              # the global registration on every re-initialisation, also at 10 Hz
#|     sweep:
#|       enabled: false                # no arcs tried at a low rate (global estimates only)
#|       around_prediction: false      # arcs at a low rate's start only, not about each prediction
#|       coarse_step: 1                # score every arc of the grid, not coarse to fine
#|   startup:
#|     enabled: false                  # no raised covariances while a start settles
#| registration:
#|   preset: paper                     # the paper's network (slower, registration/weights/paper.pt)
#|   covariance_model: point_to_point
#|   feature_reuse_max_deg: 0.0        # re-extract the source features at every guess
#| mapping:
#|   pose_graph:
#|     motion_prior:
#|       enabled: true                 # the smooth-motion factor (opt-in)
#|       model: velocity
#|     robust_kernel: cauchy
#|     factorization: cholesky
#|     batch_optimize: false           # ISAM2's online estimates are the final poses
#|   loop_closure:
#|     enabled: false                  # what --no-loop-closure sets
#|     guess_consensus: false          # RIENet and ICP must agree; ICP agreeing with the guess is not enough
#|     consistency_check: false        # closures are not checked against each other
#|     use_descriptor: false           # radius candidates only, no scan-context descriptor
#| visualization:
#|   mode: save                        # also: spawn, connect, web (tools/run_sequence.py --rerun-*)
