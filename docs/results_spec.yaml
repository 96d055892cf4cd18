# The sections of docs/results.md: their prose, the commands that measure their figures, and how
# each table is made from the files those commands write. tools/results_page.py reads this file
# and writes the page (--list, --run SECTION..., --render-only; `make bench` runs every section).
#
# A section has a name (its results folder: results/bench/NAME/, written {out} in commands), a
# title, intro and notes (markdown), commands (each split as a shell would split it, never run
# through a shell; the word `python` is the project's interpreter; `stdout: FILE` keeps the
# command's standard output in FILE of the section folder), configs (YAML files written to the
# section folder before its commands run) and either
#   table:  source (the kind of file: odometry, registration, frontend-speed, registration-speed,
#           train-step, logging), labels (the headers of the leading label columns), columns
#           (header and cell: a template such as "{ate_rmse_m:.4g}"; a field of a row with several
#           files is alias.field) and rows (labels, and file or files: {alias: path}, relative to
#           the section folder; method and sequence pick the row of a bench_odometry
#           odometry.json), or
#   static: the table as measured, for commands that print their figures instead of writing a
#           file; the page keeps it verbatim and --list marks the section static.

title: Measured results
intro: |
  Every figure was measured in this repository on a shared 2-core CPU without a GPU, by the commands above its table;
  each section writes its outputs to `results/bench/SECTION/`. Where other jobs shared the CPU the section says so:
  absolute times are then pessimistic, and only ratios timed in one process count. `tools/results_page.py` writes this
  page from `docs/results_spec.yaml`, which declares each section's commands and how its table is made from the files
  they write. `make bench` runs every command (hours on this CPU) and rewrites the page; `--run SECTION` runs one
  section, `--list` prints the commands and `--render-only` rebuilds the page from the stored outputs. A static table's
  command prints its figures instead of writing a file, so the spec keeps them.

groups:
  - title: RIENet training (the pack recipe)
    intro: |
      The recipe, the weight files and the full validation curves are in `registration/weights/MODEL_CARD.md`. `fast.pt` is
      the shipped default; `fast_teacher.pt` (step 6000) and `fast_paperloss.pt` (step 2480) are the pack recipe with and
      without the teacher's losses. The validation score is the mean over the validation sets of MIE(R)° + 10·MIE(t) m +
      10·(1 − inlier AUC): lower is better.
    sections:
      - name: train-step
        title: Training throughput
        intro: |
          `tools/bench_train_step.py` times two training steps of the fast preset (batch 2) in one process, in alternating
          rounds: the scan-folder step that trained `fast.pt` (`odom.rienet_train.Trainer` on the 78 real scans: 2048 points,
          dense matching, the paper's losses) and the pack step (crops of 1024 of the 2048 points, half the steps guided, the
          teacher's losses added). The dense (B, N, M) matching maps and their backward dominate the scan-folder step; at 1024
          points they are 4× smaller.
        commands:
          - python tools/bench_train_step.py --threads 2 --rounds 3 --steps 6 --json {out}/threads2.json
          - python tools/bench_train_step.py --threads 1 --rounds 3 --steps 6 --json {out}/threads1.json
        table:
          source: train-step
          labels: [threads]
          columns:
            - {header: scan-folder step, cell: "{old_ms:.0f} ms"}
            - {header: pack step (global / guided), cell: "{new_ms:.0f} ms ({new_global_ms:.0f} / {new_guided_ms:.0f})"}
            - {header: steps per hour, cell: "{old_steps_per_hour:,.0f} → {new_steps_per_hour:,.0f}"}
            - {header: speed-up (rounds), cell: "{speedup:.2f}× ({speedup_range})"}
          rows:
            - {labels: ["2, the other core idle"], file: threads2.json}
            - {labels: ["1, the other core idle"], file: threads1.json}
        notes: |
          With one thread beside a training run on the other core, the pack step takes 407 ms (611 / 217) against 2195 ms: 1,640
          → 8,848 steps per hour, 5.16× (rounds 4.59–5.82). The long run trains on one thread beside other work, at 5,200–6,800
          steps per hour with its validation.

      - name: train-point-count
        title: The point count
        intro: |
          Training sees 1024 of the 2048 sampled points (the crop nearest the sensor); validation and inference see all 2048.
          Against a run at 2048 points, the recipe otherwise the same, compared at equal steps on validation at 2048 points, the
          crops cost nothing on the city scans. The command is the 2048-point run's, stopped at step 600:
        commands:
          - >-
            python tools/train_pack.py --settings configs/train_teacher.json
            --init-weights registration/weights/fast.pt --override huber_beta=0.0225
            --set sampler.train_points=null --set val_every=200 --steps 1000
        static: |
          | step | 1024-point crops: score | global / guided AUC (extra_b) | 2048 points: score | global / guided AUC (extra_b) |
          |---|---|---|---|---|
          | 200 | 53.34 | 0.640 / 0.751 | 48.01 | 0.528 / 0.734 |
          | 400 | 49.09 | 0.734 / 0.776 | 54.55 | 0.678 / 0.733 |
          | 600 | 51.36 | 0.728 / 0.805 | 56.14 | 0.691 / 0.748 |
        notes: |
          On the KITTI 01 highway the pack-trained weights lose accuracy from no guess (below); the crop is a suspected cause.

      - name: train-teacher
        title: The teacher against the paper's losses alone
        intro: |
          Both runs start from `fast.pt` with the same recipe, seeds and data order, one thread each, side by side on the 2-core
          CPU; the second turns the teacher's losses off. Their validation (`history.json`, `tools/training_curve.py`) on the
          held-out real drive `extra_b`, whose gap-10 motion is about 8 m, and on the synthetic `val-a`:
        commands:
          - >-
            python tools/train_pack.py --settings configs/train_teacher.json
            --init-weights registration/weights/fast.pt --override huber_beta=0.0225 --threads 1
            --out-dir runs/teacher
          - >-
            python tools/train_pack.py --settings configs/train_teacher.json
            --set teacher=null --set sampler.guess_from_teacher=false
            --init-weights registration/weights/fast.pt --override huber_beta=0.0225 --threads 1
            --out-dir runs/paper
          - python tools/training_curve.py runs/teacher/history.json
        static: |
          | run | step | extra_b gap 10, no guess: MIE | AUC | extra_b gap 1, guided: MIE | AUC | val-a gap 10 MIE | val-a guided AUC |
          |---|---|---|---|---|---|---|---|
          | start (`fast.pt`) | 0 | 4.96° / 8.53 m | 0.590 | 0.28° / 0.13 m | 0.687 | 7.03° / 7.92 m | 0.737 |
          | paper's losses only | 2480 | 2.30° / 6.55 m | 0.723 | 0.23° / 0.10 m | 0.711 | 6.02° / 7.84 m | 0.773 |
          | + teacher | 2448 | 3.04° / 6.10 m | 0.853 | 0.25° / 0.10 m | 0.802 | 6.19° / 8.36 m | 0.833 |
        notes: |
          Within 25 minutes the teacher moves the held-out inlier AUC from 0.59 to 0.85 (no guess) and 0.69 to 0.80 (guided),
          the paper's losses alone to 0.72 and 0.71; both lower MIE(t) at gap 10 by about 2 m.

      - name: registration-gap10
        title: KITTI 01 registration at gap 10, no guess
        intro: |
          The paper's protocol on KITTI 01 (evaluation data: no weight file was chosen on it): the 30 pairs (i, i + 10) of the
          40-frame sample, 2048 points, no guess. No other job on the CPU. "ransac": `registration.global_estimator: ransac`.
        commands:
          - >-
            python tools/bench_registration.py kitti/01 --data-root ../shared/data/kitti --gap 10
            --methods rienet-fast,rienet-paper,teacher=rienet@registration/weights/fast_teacher.pt,paperloss=rienet@registration/weights/fast_paperloss.pt,teacher-ransac=rienet@registration/weights/fast_teacher.pt-ransac,s16000-ransac=rienet@registration/weights/fast_teacher_s16000.pt-ransac,wide-ransac=rienet-wide-ransac,fpfh-ransac
            --json-dir {out}/gap10
        table:
          source: registration
          labels: [method]
          columns: &registration_columns
            - {header: "MIE(R) deg", cell: "{mie_r_deg:.3f}"}
            - {header: "MIE(t) m", cell: "{mie_t_m:.3f}"}
            - {header: "MAE(R) deg", cell: "{mae_r_deg:.3f}"}
            - {header: "MAE(t) m", cell: "{mae_t_m:.3f}"}
            - {header: inlier AUC, cell: "{inlier_auc:.3f}"}
            - {header: right, cell: "{right_fraction:.3f}"}
            - {header: ms/pair, cell: "{ms_per_pair:.0f}"}
          rows:
            - {labels: ["`fast.pt`"], file: gap10/rienet-fast.json}
            - {labels: ["`paper.pt`"], file: gap10/rienet-paper.json}
            - {labels: ["`fast_teacher.pt`"], file: gap10/teacher.json}
            - {labels: ["`fast_paperloss.pt`"], file: gap10/paperloss.json}
            - {labels: ["`fast_teacher.pt`, ransac"], file: gap10/teacher-ransac.json}
            - {labels: ["`fast_teacher_s16000.pt`, ransac"], file: gap10/s16000-ransac.json}
            - {labels: ["`wide.pt`, ransac"], file: gap10/wide-ransac.json}
            - {labels: [FPFH+RANSAC], file: gap10/fpfh-ransac.json}
        notes: |
          "right": the share of pseudo targets within 0.6 m of where the ground truth puts the source point; the inlier AUC: the
          weights' AUC for right against wrong ones. "ransac" takes the same network outputs to a consensus over the maps' mutual
          best matches (registration/ransac.py) instead of the weighted SVD, for ~20 ms a pair: `fast_teacher.pt` is then below
          FPFH+RANSAC's errors in 1/20 of its time, `wide.pt` (the `wide` preset, validation's pick under ransac) 19 % and 37 %
          below them in 1/18.

      - name: registration-gap1
        title: KITTI 01 registration at gap 1, guided
        intro: |
          The 38 pairs (i, i + 1), each started from the constant-velocity guess (the previous pair's true motion, as odometry's
          motion model predicts it); "the guess" scores the guess itself.
        commands:
          - >-
            python tools/bench_registration.py kitti/01 --data-root ../shared/data/kitti --gap 1
            --init constant-velocity
            --methods init,rienet-fast-guided,teacher-guided=rienet@registration/weights/fast_teacher.pt-guided,paperloss-guided=rienet@registration/weights/fast_paperloss.pt-guided,wide-guided=rienet-wide-guided,icp
            --json-dir {out}/gap1
        table:
          source: registration
          labels: [method]
          columns:
            - {header: "MIE(R) deg", cell: "{mie_r_deg:.3f}"}
            - {header: "MIE(t) m", cell: "{mie_t_m:.3f}"}
            - {header: inlier AUC, cell: "{inlier_auc:.3f}"}
            - {header: right, cell: "{right_fraction:.3f}"}
            - {header: ms/pair, cell: "{ms_per_pair:.0f}"}
          rows:
            - {labels: [the guess], file: gap1/init.json}
            - {labels: ["`fast.pt` guided"], file: gap1/rienet-fast-guided.json}
            - {labels: ["`fast_teacher.pt` guided"], file: gap1/teacher-guided.json}
            - {labels: ["`fast_paperloss.pt` guided"], file: gap1/paperloss-guided.json}
            - {labels: ["`wide.pt` guided"], file: gap1/wide-guided.json}
            - {labels: [ICP], file: gap1/icp.json}
        notes: |
          Guided, `wide.pt` has the lowest errors and `fast_teacher.pt` the highest inlier AUC; none is closer to the truth than
          the guess in translation.

      - name: rienet-only-weights
        title: "`rienet-only` odometry by weight file"
        intro: |
          `rienet-only` is the learned front end without kiss-icp's refinement, so its odometry is the network's. KITTI 01's 40
          frames, and the first 300 frames of the demo town (264 m, held out of every training set) without loop closure. The
          config files set `odometry.rienet_weights`; without one the run uses the shipped `fast.pt`.
        configs:
          - {name: teacher.yaml, text: "odometry: {rienet_weights: registration/weights/fast_teacher.pt}"}
          - {name: paperloss.yaml, text: "odometry: {rienet_weights: registration/weights/fast_paperloss.pt}"}
        commands:
          - python tools/run_sequence.py kitti/01 --data-root ../shared/data/kitti --method rienet-only --no-progress --output {out}/k01_only_shipped
          - python tools/run_sequence.py kitti/01 --data-root ../shared/data/kitti --method rienet-only --no-progress --config {out}/teacher.yaml --output {out}/k01_only_teacher
          - python tools/run_sequence.py kitti/01 --data-root ../shared/data/kitti --method rienet-only --no-progress --config {out}/paperloss.yaml --output {out}/k01_only_paperloss
          - python tools/run_sequence.py kitti/01 --data-root ../shared/data/kitti --method kiss-icp --no-progress --output {out}/k01_kiss
          - python tools/run_sequence.py synthetic/town --frames 0:300 --no-loop-closure --method rienet-only --no-progress --output {out}/town_only_shipped
          - python tools/run_sequence.py synthetic/town --frames 0:300 --no-loop-closure --method rienet-only --no-progress --config {out}/teacher.yaml --output {out}/town_only_teacher
          - python tools/run_sequence.py synthetic/town --frames 0:300 --no-loop-closure --method rienet-only --no-progress --config {out}/paperloss.yaml --output {out}/town_only_paperloss
          - python tools/run_sequence.py synthetic/town --frames 0:300 --no-loop-closure --method kiss-icp --no-progress --output {out}/town_kiss
        table:
          source: odometry
          labels: [weights]
          columns:
            - {header: KITTI 01 RPE rot / trans, cell: "{kitti.rpe_rot_deg:.3f}° / {kitti.rpe_trans_cm:.2f} cm"}
            - {header: ATE, cell: "{kitti.ate_rmse_m:.3f} m"}
            - {header: town 0–300 t_rel, cell: "{town.kitti_t_rel_pct:.2f} %"}
            - {header: "r_rel [deg/100 m]", cell: "{town.kitti_r_rel_deg_per_100m:.2f}"}
            - {header: ATE, cell: "{town.ate_rmse_m:.2f} m"}
          rows:
            - {labels: ["`fast.pt`"], files: {kitti: k01_only_shipped/metrics.json, town: town_only_shipped/metrics.json}}
            - {labels: ["`fast_teacher.pt`"], files: {kitti: k01_only_teacher/metrics.json, town: town_only_teacher/metrics.json}}
            - {labels: ["`fast_paperloss.pt`"], files: {kitti: k01_only_paperloss/metrics.json, town: town_only_paperloss/metrics.json}}
            - {labels: [kiss-icp], files: {kitti: k01_kiss/metrics.json, town: town_kiss/metrics.json}}
        notes: |
          In `rienet-only` the constant-velocity prediction stands wherever RIENet's estimate does not fit the previous scan
          clearly better (270–279 of the town's 300 frames), so these rows measure the frames where it does as much as the
          network.

      - name: highway-validation
        title: A synthetic highway
        intro: |
          The synthetic sensor along the KITTI 01 ground-truth path (not KITTI 01's scans): 240 frames, 486 m, about 2 m per
          frame, so gap 10 spans ~20 m. It is the pack `data_packs/val_highway.npz` of `scripts/packs.sh`, one of the recipe's
          validation sets.
        commands:
          - >-
            python tools/train_pack.py --settings configs/train_teacher.json
            --set 'val_packs=["data_packs/val_highway.npz"]'
            --validate registration/weights/fast.pt registration/weights/fast_teacher.pt registration/weights/fast_paperloss.pt
        static: |
          | weights | gap 10, no guess: MIE | AUC | gap 1, guided: MIE | AUC |
          |---|---|---|---|---|
          | `fast.pt` | 16.32° / 18.88 m | 0.572 | 0.77° / 0.42 m | 0.733 |
          | `fast_teacher.pt` | 28.98° / 21.84 m | 0.846 | 0.65° / 0.29 m | 0.832 |
          | `fast_paperloss.pt` | 29.85° / 17.85 m | 0.635 | 0.69° / 0.33 m | 0.778 |
        notes: |
          As on KITTI 01: from no guess with the SVD no weight file registers highway pairs; guided, `fast_teacher.pt` is best.

  - title: Odometry
    intro: |
      `rienet` is the default pipeline (kiss-icp from the prediction, re-initialised by RIENet where the prediction cannot
      be trusted, RIENet on each keyframe as it begins, loop closure, the GTSAM pose graph); `rienet, every_frame` adds
      RIENet's guided match on every frame; `kiss-icp` is kiss-icp alone. RPE is per frame; t_rel [%] and r_rel [deg/100 m]
      are the KITTI devkit's drift over segments of 100–800 m (KITTI 01's 39 m sample has none); ATE is after SE(3)
      alignment; the end error is the last frame's position error with the first poses made to coincide, the drift a loop
      closure removes and ATE's alignment spreads out. `synthetic/NN` is a simulated 64-beam sensor driven through a
      procedural town along the ground-truth path of KITTI sequence NN: the same path and devkit metric as the real
      sequence, not comparable with published figures on its real scans.
    sections:
      - name: kitti01
        title: KITTI 01 (40 frames, ~39 m of highway)
        intro: |
          Five alternating rounds on a quiet CPU: times and ratios are medians over the rounds, each round's ratio against the
          kiss-icp run just before it (accuracy is round 1's; the runs are deterministic). Each frame's time includes reading
          its scan.
        commands:
          - python tools/bench_odometry.py kitti/01 --data-root ../shared/data/kitti --methods kiss-icp,rienet --repeat 5 --output {out}
        table:
          source: odometry
          labels: [method]
          columns:
            - {header: "RPE rot [deg/frame]", cell: "{rpe_rot_deg:.4g}"}
            - {header: "RPE trans [m/frame]", cell: "{rpe_trans_m:.4g}"}
            - {header: "ATE [m]", cell: "{ate_rmse_m:.4g}"}
            - {header: "end error [m]", cell: "{end_error_m:.4g}"}
            - {header: s/frame, cell: "{seconds_per_frame:.4g}"}
            - {header: time vs kiss-icp (rounds), cell: "{time_vs_kiss_icp}"}
            - {header: ICP seeds, cell: "{icp_seeded_by_rienet}"}
            - {header: fallbacks, cell: "{fallbacks}"}
          rows:
            - {labels: [kiss-icp], file: odometry.json, method: kiss-icp}
            - {labels: [rienet], file: odometry.json, method: rienet}
        notes: |
          RIENet does not run frame to frame here: at the 10 Hz start ICP from zero motion fits within 0.5 m (`reinit.global_fit_m`)
          and every other frame takes kiss-icp from the prediction: the chain is kiss-icp's (RPE equal to 12 digits). RIENet runs
          on each keyframe as it begins, for their factors (none fits clearly better here) and the live inlier map.

      - name: synthetic-kitti-paths
        title: Synthetic sensor along the KITTI paths
        intro: |
          Eight KITTI ground-truth paths (`../shared/data/kitti-gt-poses/NN.txt`), held out but for the degeneracy check's
          thresholds (set on 08's start). `rienet` is the default (RIENet on re-initialisations and keyframes); `rienet,
          every_frame` runs RIENet on every frame, and its rows but 08's ran without the degeneracy check and the bounded
          re-initialisation.
        configs:
          - {name: every_frame.yaml, text: "odometry: {rienet_schedule: every_frame}"}
        commands:
          - >-
            python tools/bench_odometry.py synthetic/00 synthetic/02 synthetic/05 synthetic/06
            synthetic/07 synthetic/08 synthetic/09 synthetic/10
            --path-from ../shared/data/kitti-gt-poses --methods kiss-icp,rienet --config {out}/every_frame.yaml --output {out}
          - >-
            python tools/bench_odometry.py synthetic/00 synthetic/02 synthetic/05 synthetic/06
            synthetic/07 synthetic/08 synthetic/09 synthetic/10
            --path-from ../shared/data/kitti-gt-poses --methods rienet --output {out}/triggers
        table:
          source: odometry
          labels: [path, method]
          columns: &odometry_columns
            - {header: "t_rel [%]", cell: "{kitti_t_rel_pct:.4g}"}
            - {header: "r_rel [deg/100 m]", cell: "{kitti_r_rel_deg_per_100m:.4g}"}
            - {header: "ATE [m]", cell: "{ate_rmse_m:.4g}"}
            - {header: "end error [m]", cell: "{end_error_m:.4g}"}
            - {header: "RPE rot [deg]", cell: "{rpe_rot_deg:.4g}"}
            - {header: "RPE trans [m]", cell: "{rpe_trans_m:.4g}"}
            - {header: loop closures, cell: "{loop_closures}"}
          rows:
            - {labels: ["00: 4541 frames, 3.72 km", kiss-icp], file: odometry.json, sequence: synthetic/00, method: kiss-icp}
            - {labels: ["", rienet], file: triggers/odometry.json, sequence: synthetic/00, method: rienet}
            - {labels: ["", "rienet, every_frame"], file: odometry.json, sequence: synthetic/00, method: rienet}
            - {labels: ["02: 4661 frames, 5.1 km", kiss-icp], file: odometry.json, sequence: synthetic/02, method: kiss-icp}
            - {labels: ["", rienet], file: triggers/odometry.json, sequence: synthetic/02, method: rienet}
            - {labels: ["", "rienet, every_frame"], file: odometry.json, sequence: synthetic/02, method: rienet}
            - {labels: ["05: 2761 frames, 2.21 km, a 7 s stop", kiss-icp], file: odometry.json, sequence: synthetic/05, method: kiss-icp}
            - {labels: ["", rienet], file: triggers/odometry.json, sequence: synthetic/05, method: rienet}
            - {labels: ["", "rienet, every_frame"], file: odometry.json, sequence: synthetic/05, method: rienet}
            - {labels: ["06: 1101 frames, 1.23 km", kiss-icp], file: odometry.json, sequence: synthetic/06, method: kiss-icp}
            - {labels: ["", rienet], file: triggers/odometry.json, sequence: synthetic/06, method: rienet}
            - {labels: ["", "rienet, every_frame"], file: odometry.json, sequence: synthetic/06, method: rienet}
            - {labels: ["07: 1101 frames, 0.69 km, a 5 s stop", kiss-icp], file: odometry.json, sequence: synthetic/07, method: kiss-icp}
            - {labels: ["", rienet], file: triggers/odometry.json, sequence: synthetic/07, method: rienet}
            - {labels: ["", "rienet, every_frame"], file: odometry.json, sequence: synthetic/07, method: rienet}
            - {labels: ["08: 4071 frames, 3.22 km", kiss-icp], file: odometry.json, sequence: synthetic/08, method: kiss-icp}
            - {labels: ["", rienet], file: triggers/odometry.json, sequence: synthetic/08, method: rienet}
            - {labels: ["", "rienet, every_frame"], file: odometry.json, sequence: synthetic/08, method: rienet}
            - {labels: ["09: 1591 frames, 1.71 km", kiss-icp], file: odometry.json, sequence: synthetic/09, method: kiss-icp}
            - {labels: ["", rienet], file: triggers/odometry.json, sequence: synthetic/09, method: rienet}
            - {labels: ["", "rienet, every_frame"], file: odometry.json, sequence: synthetic/09, method: rienet}
            - {labels: ["10: 1201 frames, 0.92 km", kiss-icp], file: odometry.json, sequence: synthetic/10, method: kiss-icp}
            - {labels: ["", rienet], file: triggers/odometry.json, sequence: synthetic/10, method: rienet}
            - {labels: ["", "rienet, every_frame"], file: odometry.json, sequence: synthetic/10, method: rienet}
        notes: |
          - `rienet` has the lower ATE than kiss-icp on all eight paths and the lower t_rel on six (00 −23 %, 02 −29 %, 07 −11
          %, 08 −70 %, 09 and 10 −1 %; 05 +3 %, 06 +10 %); its end error is higher on 06 (0.45 m against 0.36 m) and 08.
          - synthetic/08 starts degenerate: the KITTI 08 poses climb 9.3 m in their first 50 frames, 4.8 m of it in frames 24–50
          while the car moves 1.5 m (the ground truth's altitude drift near a standstill), and the path-following ground climbs
          with them. Scans 16–24 keep 29–196 registration points (0.2–0.4 m per frame): kiss-icp's ICP diverges there and keeps
          its results; the learned front end keeps ICP's start (`odometry.degeneracy`). kiss-icp from frame 30 (`--frames
          30:4071`) reaches t_rel 0.189 % and ATE 1.125 m. `rienet`'s end error (9.22 m against kiss-icp's 6.60 m) is a heading
          offset from that start (1.5° by frame 10, 2.1° at the end), which ATE and t_rel do not see.
          - On synthetic/02 `rienet, every_frame`'s 8 right closures come too late (frames 4595–4623); `rienet` closes 30 loops.
          All lose ~3° at frames 921 and 949 (scans of 18.7k and 13.1k points).
          - `rienet` against `rienet, every_frame`: t_rel within 2 % on 07, 09 and 10, lower on 00 (−6 %) and 02 (−31 %), higher
          on 05 (+18 %), 06 (+23 %) and 08 (+17 %), where RIENet's sampling seed moves it as much ("RIENet only where it can
          change the outcome").

      - name: town
        title: The synthetic town (1 km with a revisit)
        intro: |
          `synthetic/town` is the demo (`make demo`): 1028 frames, 999.8 m, a lap of a procedural town and a revisit of its
          start, 64 beams. `synthetic/town16` is the same town seen by a 16-beam sensor (`configs/sparse16.yaml`, 1046 frames),
          on which kiss-icp drifts more.
        commands:
          - python tools/bench_odometry.py synthetic/town --methods kiss-icp,rienet --output {out}/town
          - python tools/bench_odometry.py synthetic/town16 --config configs/sparse16.yaml --methods kiss-icp,rienet --output {out}/town16
        table:
          source: odometry
          labels: [sequence, method]
          columns: *odometry_columns
          rows:
            - {labels: [synthetic/town, kiss-icp], file: town/odometry.json, method: kiss-icp}
            - {labels: [synthetic/town, rienet], file: town/odometry.json, method: rienet}
            - {labels: [synthetic/town16, kiss-icp], file: town16/odometry.json, method: kiss-icp}
            - {labels: [synthetic/town16, rienet], file: town16/odometry.json, method: rienet}
        notes: |
          The closures cut the town's end error to a third of kiss-icp's and ATE by less: kiss-icp's error there is mostly
          height that comes and goes with the terrain.

      - name: schedule-accuracy
        title: RIENet only where it can change the outcome (`rienet_schedule`)
        intro: |
          `triggers` (the default) runs RIENet only on re-initialisations and keyframes, `every_frame` on every frame
          (docs/decisions.md). Other jobs shared the CPU. `registration.seed` draws RIENet's 2048 points from each scan's
          voxels: the seed-1 runs repeat the 08 path with other draws, everything else the same.
        configs:
          - {name: every_frame.yaml, text: "odometry: {rienet_schedule: every_frame}"}
          - {name: every_frame_seed1.yaml, text: "{odometry: {rienet_schedule: every_frame}, registration: {seed: 1}}"}
          - {name: seed1.yaml, text: "registration: {seed: 1}"}
        commands:
          - python tools/run_sequence.py synthetic/town --method kiss-icp --no-progress --output {out}/town_kiss-icp
          - python tools/run_sequence.py synthetic/town --config {out}/every_frame.yaml --no-progress --output {out}/town_every_frame
          - python tools/run_sequence.py synthetic/town --no-progress --output {out}/town_triggers
          - >-
            python tools/run_sequence.py synthetic/08 --path-from ../shared/data/kitti-gt-poses --config {out}/every_frame.yaml
            --no-progress --output {out}/syn08_every_frame
          - >-
            python tools/run_sequence.py synthetic/08 --path-from ../shared/data/kitti-gt-poses
            --no-progress --output {out}/syn08_triggers
          - >-
            python tools/run_sequence.py synthetic/08 --path-from ../shared/data/kitti-gt-poses --config {out}/every_frame_seed1.yaml
            --no-progress --output {out}/syn08_every_frame_seed1
          - >-
            python tools/run_sequence.py synthetic/08 --path-from ../shared/data/kitti-gt-poses --config {out}/seed1.yaml
            --no-progress --output {out}/syn08_triggers_seed1
          - python tools/bench_odometry.py kitti/01 --data-root ../shared/data/kitti --drop-frames 0.3 --drop-seed 1 --methods rienet --config {out}/every_frame.yaml --output {out}/ef_drop_kitti01
          - python tools/bench_odometry.py kitti/01 --data-root ../shared/data/kitti --drop-frames 0.3 --drop-seed 1 --methods rienet --output {out}/drop_kitti01
          - >-
            python tools/bench_odometry.py synthetic/town --drop-frames 0.3 --drop-seed 1 --methods rienet,rienet-no-loop-closure
            --config {out}/every_frame.yaml --output {out}/ef_drop_town
          - >-
            python tools/bench_odometry.py synthetic/town --drop-frames 0.3 --drop-seed 1 --methods rienet,rienet-no-loop-closure
            --output {out}/drop_town
          - >-
            python tools/bench_odometry.py synthetic/08 --path-from ../shared/data/kitti-gt-poses/08.txt --drop-frames 0.3 --drop-seed 1 --methods rienet
            --config {out}/every_frame.yaml --output {out}/ef_drop_syn08
          - >-
            python tools/bench_odometry.py synthetic/08 --path-from ../shared/data/kitti-gt-poses/08.txt --drop-frames 0.3 --drop-seed 1 --methods rienet
            --output {out}/drop_syn08
        table:
          source: odometry
          labels: [sequence, method]
          columns:
            - {header: "t_rel [%]", cell: "{kitti_t_rel_pct:.4g}"}
            - {header: "ATE [m]", cell: "{ate_rmse_m:.4g}"}
            - {header: "end error [m]", cell: "{end_error_m:.4g}"}
            - {header: "RPE rot [deg]", cell: "{rpe_rot_deg:.4g}"}
            - {header: "RPE trans [m]", cell: "{rpe_trans_m:.4g}"}
            - {header: loop closures, cell: "{loop_closures}"}
            - {header: "ms/frame", cell: "{ms_per_frame:.0f}"}
            - {header: "peak RSS [MiB]", cell: "{peak_rss_mb:.0f}"}
          rows:
            - {labels: ["synthetic/town, 1028 frames", kiss-icp], file: town_kiss-icp/metrics.json, method: kiss-icp}
            - {labels: ["", "rienet, every_frame"], file: town_every_frame/metrics.json, method: rienet}
            - {labels: ["", "rienet, triggers"], file: town_triggers/metrics.json, method: rienet}
            - {labels: ["synthetic/08, 4071 frames", "rienet, every_frame"], file: syn08_every_frame/metrics.json, method: rienet}
            - {labels: ["", "rienet, triggers"], file: syn08_triggers/metrics.json, method: rienet}
            - {labels: ["synthetic/08, RIENet's sampling seed 1", "rienet, every_frame"], file: syn08_every_frame_seed1/metrics.json, method: rienet}
            - {labels: ["", "rienet, triggers"], file: syn08_triggers_seed1/metrics.json, method: rienet}
            - {labels: ["KITTI 01, 30 % dropped (29 of 40)", "rienet, every_frame"], file: ef_drop_kitti01/odometry.json, method: rienet}
            - {labels: ["", "rienet, triggers"], file: drop_kitti01/odometry.json, method: rienet}
            - {labels: ["synthetic/town, 30 % dropped (719 of 1028)", "rienet, every_frame"], file: ef_drop_town/odometry.json, method: rienet}
            - {labels: ["", "rienet, triggers"], file: drop_town/odometry.json, method: rienet}
            - {labels: ["synthetic/08, 30 % dropped (2834 of 4071)", "rienet, every_frame"], file: ef_drop_syn08/odometry.json, method: rienet}
            - {labels: ["", "rienet, triggers"], file: drop_syn08/odometry.json, method: rienet}
        notes: |
          - On KITTI 01 both give kiss-icp's trajectory, also with 30 % dropped. On the town `triggers` is slightly better in
          t_rel, ATE and end error and within 0.2 % in RPE, also with 30 % dropped. The times are from runs under different loads.
          - Along the KITTI 08 path the sampling seed moves t_rel as much as the schedule does: `every_frame` 0.121 % and 0.140 %
          (seeds 0 and 1), `triggers` 0.141 % and 0.132 %; over both seeds `triggers` has a 5 % higher t_rel and a 6 % lower ATE
          (0.592 m against 0.631 m), RPE within 0.5 % in every run. With 30 % dropped `triggers` has a 2 % higher t_rel, the same
          ATE (0.415 m) and end error (10.2 m).

      - name: dropped-frames
        title: A lossy sensor link (30 % of the frames dropped)
        intro: |
          `--drop-frames 0.3 --drop-seed 1` drops each frame but the first with probability 0.3, the same frames for every
          method. kiss-icp predicts one scan's motion for the next whatever time has passed; the learned front end predicts over
          as many sensor periods as the timestamps say have passed (`odometry.interval_aware_prediction`), and keeps an ICP
          result beyond its motion bounds when it fits the previous scan clearly better
          (`fallback.icp_beyond_bounds_fit_ratio`). Single rounds, accuracy only.
        commands:
          - python tools/bench_odometry.py kitti/01 --data-root ../shared/data/kitti --drop-frames 0.3 --drop-seed 1 --methods kiss-icp,rienet --output {out}/kitti01
          - python tools/bench_odometry.py synthetic/town --drop-frames 0.3 --drop-seed 1 --methods kiss-icp,rienet,rienet-no-loop-closure --output {out}/town
          - python tools/bench_odometry.py synthetic/town16 --config configs/sparse16.yaml --drop-frames 0.3 --drop-seed 1 --methods kiss-icp,rienet --output {out}/town16
          - python tools/bench_odometry.py synthetic/08 --path-from ../shared/data/kitti-gt-poses/08.txt --drop-frames 0.3 --drop-seed 1 --methods kiss-icp,rienet --output {out}/syn08
        table:
          source: odometry
          labels: [sequence (frames kept), method]
          columns:
            - {header: "RPE rot [deg]", cell: "{rpe_rot_deg:.4g}"}
            - {header: "RPE trans [m]", cell: "{rpe_trans_m:.4g}"}
            - {header: "ATE [m]", cell: "{ate_rmse_m:.4g}"}
            - {header: "end error [m]", cell: "{end_error_m:.4g}"}
            - {header: "t_rel [%]", cell: "{kitti_t_rel_pct:.4g}"}
            - {header: "r_rel [deg/100 m]", cell: "{kitti_r_rel_deg_per_100m:.4g}"}
            - {header: loop closures, cell: "{loop_closures}"}
          rows:
            - {labels: [KITTI 01 (29 of 40), kiss-icp], file: kitti01/odometry.json, method: kiss-icp}
            - {labels: [KITTI 01 (29 of 40), rienet], file: kitti01/odometry.json, method: rienet}
            - {labels: [synthetic/town (719 of 1028), kiss-icp], file: town/odometry.json, method: kiss-icp}
            - {labels: [synthetic/town (719 of 1028), rienet], file: town/odometry.json, method: rienet}
            - {labels: [synthetic/town (719 of 1028), rienet --no-loop-closure], file: town/odometry.json, method: rienet-no-loop-closure}
            - {labels: ["synthetic/town16, 16 beams (734 of 1046)", kiss-icp], file: town16/odometry.json, method: kiss-icp}
            - {labels: ["synthetic/town16, 16 beams (734 of 1046)", rienet], file: town16/odometry.json, method: rienet}
            - {labels: [synthetic/08 (2834 of 4071), kiss-icp], file: syn08/odometry.json, method: kiss-icp}
            - {labels: [synthetic/08 (2834 of 4071), rienet], file: syn08/odometry.json, method: rienet}
        notes: |
          With every frame kiss-icp's t_rel is 0.469 % on synthetic/08 and 0.1427 % on the town. On KITTI 01 (about 1 m per
          frame, inside kiss-icp's threshold) the gaps cost it little.

      - name: deskewing
        title: Scans with per-point times (deskewing)
        intro: |
          `.pcd` and `.ply` scans with a per-point time field (kiss-icp's names: `t`, `timestamp`, `timestamps`, `time`,
          `stamps`) reach kiss-icp's deskewing in both front ends. With `data.synthetic.sweep_distortion: true` the synthetic
          sensor spins while it moves and writes each point's time. The 1 km town's drive (by its seed) with such a sensor,
          deskewed and left skewed (`odometry.kiss_icp.deskew: false`); accuracy only.
        configs:
          - {name: sweep.yaml, text: "data: {synthetic: {seed: 1290192804, sweep_distortion: true}}"}
          - {name: skewed.yaml, text: "{data: {synthetic: {seed: 1290192804, sweep_distortion: true}}, odometry: {kiss_icp: {deskew: false}}}"}
        commands:
          - python tools/bench_odometry.py synthetic/town-sweep --config {out}/sweep.yaml --methods kiss-icp,rienet,rienet-no-loop-closure --output {out}/deskewed
          - python tools/bench_odometry.py synthetic/town-sweep --config {out}/skewed.yaml --methods kiss-icp,rienet --output {out}/skewed
        table:
          source: odometry
          labels: [scans, method]
          columns: *odometry_columns
          rows:
            - {labels: [deskewed, kiss-icp], file: deskewed/odometry.json, method: kiss-icp}
            - {labels: [deskewed, rienet], file: deskewed/odometry.json, method: rienet}
            - {labels: [deskewed, rienet --no-loop-closure], file: deskewed/odometry.json, method: rienet-no-loop-closure}
            - {labels: [left skewed, kiss-icp], file: skewed/odometry.json, method: kiss-icp}
            - {labels: [left skewed, rienet], file: skewed/odometry.json, method: rienet}
        notes: |
          Deskewed, `rienet`'s per-frame RPE is within two standard errors of kiss-icp's (paired +0.00011 ± 0.00010°, +0.20 ±
          0.12 mm); it deskews once, by the previous frame's motion, as kiss-icp does. Left skewed, the closures keep its end
          error at 0.85 m where kiss-icp's reaches 9.0 m.

  - title: Where the motion model breaks
    intro: |
      Low frame rates, dropped frames and starts at speed, where kiss-icp's constant-velocity prediction is wrong
      (`odom/reinit.py`; the triggers and the choice of hypothesis: docs/decisions.md). `kiss-icp+fpfh` is kiss-icp
      re-initialised by FPFH+RANSAC (open3d), the classical peer; `rienet` re-initialises with RIENet's global regime.
    sections:
      - name: robustness
        title: Frame steps and dropped frames
        intro: |
          Every method at frame steps 1, 2, 4 and 8 and with 30 % of the frames dropped (seed 0), on KITTI 01's first 40 frames
          and on the first 400 scans of the synthetic sensor along the KITTI 08 path. RIENet: `fast_teacher_s16000.pt`, the
          teacher run's best, from no guess with the consensus over its matches (`registration.global_estimator: ransac`).
        configs:
          - {name: consensus.yaml, text: "registration: {global_estimator: ransac}"}
        commands:
          - >-
            python tools/bench_robustness.py kitti/01 synthetic/08 --data-root ../shared/data/kitti
            --path-from ../shared/data/kitti-gt-poses --frames 0:40 --max-frames 400
            --weights registration/weights/fast_teacher_s16000.pt --config {out}/consensus.yaml --output {out}
        table:
          source: odometry
          labels: [sequence, condition, method]
          columns:
            - {header: frames, cell: "{frames}"}
            - {header: "t_rel [%]", cell: "{kitti_t_rel_pct:.2f}"}
            - {header: "RPE rot [deg]", cell: "{rpe_rot_deg:.4f}"}
            - {header: "RPE trans [cm]", cell: "{rpe_trans_cm:.2f}"}
            - {header: "ATE [m]", cell: "{ate_rmse_m:.3f}"}
            - {header: "end error [m]", cell: "{end_error_m:.2f}"}
            - {header: "ms/frame", cell: "{ms_per_frame:.0f}"}
            - {header: re-initialisations, cell: "{reinit_summary}"}
            - {header: "ms per re-initialisation", cell: "{ms_per_reinit:.0f}"}
            - {header: "ms per global estimate", cell: "{ms_per_global_estimate:.0f}"}
          rows:
            - {labels: ["KITTI 01, frames 0–39", "step 1", kiss-icp], file: kitti_01/step1/kiss-icp/metrics.json, method: kiss-icp}
            - {labels: ["KITTI 01, frames 0–39", "step 1", kiss-icp+fpfh], file: kitti_01/step1/kiss-icp+fpfh/metrics.json, method: kiss-icp+fpfh}
            - {labels: ["KITTI 01, frames 0–39", "step 1", rienet], file: kitti_01/step1/rienet/metrics.json, method: rienet}
            - {labels: ["KITTI 01, frames 0–39", "step 2", kiss-icp], file: kitti_01/step2/kiss-icp/metrics.json, method: kiss-icp}
            - {labels: ["KITTI 01, frames 0–39", "step 2", kiss-icp+fpfh], file: kitti_01/step2/kiss-icp+fpfh/metrics.json, method: kiss-icp+fpfh}
            - {labels: ["KITTI 01, frames 0–39", "step 2", rienet], file: kitti_01/step2/rienet/metrics.json, method: rienet}
            - {labels: ["KITTI 01, frames 0–39", "step 4", kiss-icp], file: kitti_01/step4/kiss-icp/metrics.json, method: kiss-icp}
            - {labels: ["KITTI 01, frames 0–39", "step 4", kiss-icp+fpfh], file: kitti_01/step4/kiss-icp+fpfh/metrics.json, method: kiss-icp+fpfh}
            - {labels: ["KITTI 01, frames 0–39", "step 4", rienet], file: kitti_01/step4/rienet/metrics.json, method: rienet}
            - {labels: ["KITTI 01, frames 0–39", "step 8", kiss-icp], file: kitti_01/step8/kiss-icp/metrics.json, method: kiss-icp}
            - {labels: ["KITTI 01, frames 0–39", "step 8", kiss-icp+fpfh], file: kitti_01/step8/kiss-icp+fpfh/metrics.json, method: kiss-icp+fpfh}
            - {labels: ["KITTI 01, frames 0–39", "step 8", rienet], file: kitti_01/step8/rienet/metrics.json, method: rienet}
            - {labels: ["KITTI 01, frames 0–39", "drop 30 %", kiss-icp], file: kitti_01/drop30pct/kiss-icp/metrics.json, method: kiss-icp}
            - {labels: ["KITTI 01, frames 0–39", "drop 30 %", kiss-icp+fpfh], file: kitti_01/drop30pct/kiss-icp+fpfh/metrics.json, method: kiss-icp+fpfh}
            - {labels: ["KITTI 01, frames 0–39", "drop 30 %", rienet], file: kitti_01/drop30pct/rienet/metrics.json, method: rienet}
            - {labels: ["synthetic/08, 400 scans", "step 1", kiss-icp], file: synthetic_08/step1/kiss-icp/metrics.json, method: kiss-icp}
            - {labels: ["synthetic/08, 400 scans", "step 1", kiss-icp+fpfh], file: synthetic_08/step1/kiss-icp+fpfh/metrics.json, method: kiss-icp+fpfh}
            - {labels: ["synthetic/08, 400 scans", "step 1", rienet], file: synthetic_08/step1/rienet/metrics.json, method: rienet}
            - {labels: ["synthetic/08, 400 scans", "step 2", kiss-icp], file: synthetic_08/step2/kiss-icp/metrics.json, method: kiss-icp}
            - {labels: ["synthetic/08, 400 scans", "step 2", kiss-icp+fpfh], file: synthetic_08/step2/kiss-icp+fpfh/metrics.json, method: kiss-icp+fpfh}
            - {labels: ["synthetic/08, 400 scans", "step 2", rienet], file: synthetic_08/step2/rienet/metrics.json, method: rienet}
            - {labels: ["synthetic/08, 400 scans", "step 4", kiss-icp], file: synthetic_08/step4/kiss-icp/metrics.json, method: kiss-icp}
            - {labels: ["synthetic/08, 400 scans", "step 4", kiss-icp+fpfh], file: synthetic_08/step4/kiss-icp+fpfh/metrics.json, method: kiss-icp+fpfh}
            - {labels: ["synthetic/08, 400 scans", "step 4", rienet], file: synthetic_08/step4/rienet/metrics.json, method: rienet}
            - {labels: ["synthetic/08, 400 scans", "step 8", kiss-icp], file: synthetic_08/step8/kiss-icp/metrics.json, method: kiss-icp}
            - {labels: ["synthetic/08, 400 scans", "step 8", kiss-icp+fpfh], file: synthetic_08/step8/kiss-icp+fpfh/metrics.json, method: kiss-icp+fpfh}
            - {labels: ["synthetic/08, 400 scans", "step 8", rienet], file: synthetic_08/step8/rienet/metrics.json, method: rienet}
            - {labels: ["synthetic/08, 400 scans", "drop 30 %", kiss-icp], file: synthetic_08/drop30pct/kiss-icp/metrics.json, method: kiss-icp}
            - {labels: ["synthetic/08, 400 scans", "drop 30 %", kiss-icp+fpfh], file: synthetic_08/drop30pct/kiss-icp+fpfh/metrics.json, method: kiss-icp+fpfh}
            - {labels: ["synthetic/08, 400 scans", "drop 30 %", rienet], file: synthetic_08/drop30pct/rienet/metrics.json, method: rienet}
        notes: |
          - kiss-icp alone loses KITTI 01 at every 8th frame (8 m, a 21° turn); both re-initialisations keep it (the sweep's
          arcs, docs/decisions.md). RIENet's consensus wins one re-initialisation at every 2nd and 8th frame, as FPFH's does, for
          a lower RPE than FPFH's at both (0.0608° / 3.29 cm, 0.0840° / 6.49 cm against 0.0609° / 3.30, 0.0844° / 6.52) and the
          same elsewhere (at full rate kiss-icp's chain). With the SVD no RIENet estimate is kept (every 8th: 0.0876° / 6.44 cm).
          - Along the KITTI 08 path `rienet` has the lowest t_rel at every frame (0.40 %; kiss-icp+fpfh and kiss-icp 0.57 %),
          every 2nd (0.63 %; 1.42 %, 4.96 %), every 4th (1.41 %; 6.77 %, 28.79 %) and with 30 % dropped (1.34 %; 1.47 %, 4.58
          %): the motion bounds, the arcs, the interval-aware prediction and the degeneracy check. At every 8th frame both
          re-initialisations run the arcs' chain (4.35 %; kiss-icp 37.7 %); the climbing start's weak consensuses (4 and 18
          inliers, 44° and 34° off) are refused (`reinit.min_consensus_inliers`): admitted, one won and t_rel was 21.4 %.
          - Time per re-initialisation, sweep and hypotheses' ICP included (no other job on the CPU; the shared host's speed
          drifts, so compare within this table): KITTI 01 `rienet` 0.49, 0.48, 0.64 s, `kiss-icp+fpfh` 5.09,
          4.09, 4.20 s at steps 2, 4, 8 (10.3×, 8.6×, 6.6×), 0.62 s against 3.35 s with 30 % dropped (5.4×); the global
          registration alone 0.22–0.26 s (the consensus included) against 3.34–4.78 s (15–18×). On the smaller synthetic scans
          FPFH is fast too (0.23–0.66 s against 0.23–0.29 s): 0.34 and 0.30 s against 0.28 and 0.39 s at steps 4 and 8 (0.8×,
          1.3×), 0.48 s against 0.91 s with 30 % dropped. At KITTI 01's 10 Hz start neither runs (`reinit.global_fit_m`).

  - title: Speed
    intro: |
      The targets are a learned front end within 1.2× kiss-icp's time per frame at full rate, and a fast-preset registration
      within 60 ms and 1 GB of memory.
    sections:
      - name: frontend-speed
        title: The front ends frame by frame
        intro: |
          `tools/bench_speed.py` runs both front ends in one process, each taking every frame in turn with the scans read
          beforehand, so that load drifts hit both alike. The 78 real KITTI raw scans are a slow urban drive, KITTI 01 a highway
          at about 1 m per frame. By stage (medians over rounds): prepare is RIENet's input (voxels, sampling, kNN, DGCNN
          features), rienet the frame-to-frame match and its checks, refine kiss-icp's ICP. "Without re-initialisation" takes
          the start's one-off re-initialisation out.
        configs:
          - {name: every_frame.yaml, text: "odometry: {rienet_schedule: every_frame}"}
        commands:
          - python tools/bench_speed.py ../shared/data/kitti-raw-2011_09_26/velodyne --rounds 2 --json {out}/city_triggers.json
          - python tools/bench_speed.py ../shared/data/kitti-raw-2011_09_26/velodyne --rounds 2 --config {out}/every_frame.yaml --json {out}/city_every_frame.json
          - python tools/bench_speed.py kitti/01 --data-root ../shared/data/kitti --rounds 3 --json {out}/kitti01_triggers.json
          - python tools/bench_speed.py kitti/01 --data-root ../shared/data/kitti --rounds 3 --config {out}/every_frame.yaml --json {out}/kitti01_every_frame.json
        table:
          source: frontend-speed
          labels: [scans, schedule]
          columns:
            - {header: "kiss-icp [ms/frame]", cell: "{baseline_range}"}
            - {header: "rienet [ms/frame]", cell: "{candidate_range}"}
            - {header: rienet / kiss-icp (rounds), cell: "{ratio:.3f} ({ratio_range})"}
            - {header: without re-initialisation, cell: "{ratio_without_reinit:.3f}"}
            - header: "rienet by stage [ms/frame]: prepare / rienet / refine / covariance / keyframe / reinit / other"
              cell: "{prepare_ms:.1f} / {rienet_ms:.1f} / {refine_ms:.1f} / {covariance_ms:.1f} / {keyframe_ms:.1f} / {reinit_ms:.1f} / {other_ms:.1f}"
          rows:
            - {labels: ["KITTI raw city, 78 frames", "triggers (default)"], file: city_triggers.json}
            - {labels: ["", every_frame], file: city_every_frame.json}
            - {labels: ["KITTI 01 highway, 40 frames", "triggers (default)"], file: kitti01_triggers.json}
            - {labels: ["", every_frame], file: kitti01_every_frame.json}
        notes: |
          No other job on the CPU. The default (`triggers`) is within 1.2× on KITTI 01 (1.18×) and misses it on the city scans
          (1.24×), where it adds a fixed ~11 ms a frame to kiss-icp's 43 ms: the ICP-only frames' fit covariance (3.3 ms,
          docs/decisions.md), the degeneracy check's normals and information (in refine), keyframes, the graph and bookkeeping.
          Both KD-trees per scan are queried single-threaded: OpenMP queries of a few hundred points cost more than they save,
          the more so with the other core busy. `every_frame` takes 2.74× and 1.42×. At both 10 Hz starts ICP from zero motion
          fits within 0.5 m, so RIENet's global pass does not run (`reinit.global_fit_m`).

      - name: registration-speed
        title: Registration
        intro: |
          `register()` on KITTI 01 pairs with the fast preset: 2048 points, the target's features cached, median timings;
          random-init weights, since the speed does not depend on the weight values. Each run also times kiss-icp's registration
          of the same pairs. Quiet CPU. In odometry every scan is prepared once (it is the next frame's target), so the
          per-frame network cost is the "source already prepared" column.
        commands:
          - python tools/bench_registration.py --speed --preset fast --json {out}/run1.json
          - python tools/bench_registration.py --speed --preset fast --json {out}/run2.json
          - python tools/bench_registration.py --speed --preset fast --json {out}/run3.json
        table:
          source: registration-speed
          labels: [run]
          columns:
            - {header: raw 122k-point source + init, cell: "{ms_median:.1f} ms"}
            - {header: source already prepared, cell: "{prepared_source_ms_median:.1f} ms"}
            - {header: no init, cell: "{no_init_ms_median:.1f} ms"}
            - {header: source preprocessing, cell: "{preprocess_ms_median:.1f} ms"}
            - {header: peak RSS, cell: "{peak_rss_mb:.0f} MB"}
            - {header: kiss-icp same run, cell: "{kiss_icp_ms_median:.1f} ms"}
            - {header: ratio, cell: "{ratio_to_kiss_icp:.2f}"}
          rows:
            - {labels: ["1"], file: run1.json}
            - {labels: ["2"], file: run2.json}
            - {labels: ["3"], file: run3.json}

      - name: rerun-logging
        title: rerun logging
        intro: |
          `odom.rerun_viz.benchmark_logging`: the rerun visualizer (mode save) on 300 synthetic frames, a 120k-point scan, 1024
          inliers and a 300k-point map every 5th frame; logging calls only: under 10 % of any frame slower than ~24 ms.
        commands:
          - argv: >-
              python -c "import dataclasses, json; from odom.rerun_viz import benchmark_logging;
              print(json.dumps(dataclasses.asdict(benchmark_logging())))"
            stdout: logging.json
        table:
          source: logging
          labels: [frames]
          columns:
            - {header: ms per frame, cell: "{ms_per_frame:.1f}–{ms_per_frame_incl_close:.1f}"}
          rows:
            - {labels: ["300"], file: logging.json}

  - title: Ablations
    intro: |
      Options that are in the code, measured against the default with the option's config and nothing else changed. Each
      table gives the commands of both sides. All ran RIENet on every frame (`rienet_schedule: every_frame`), where its
      frame-to-frame estimate takes part in each frame.
    sections:
      - name: ablation-seed-gate
        title: ICP seeds only beyond kiss-icp's correspondence window
        intro: |
          An accepted RIENet estimate seeds kiss-icp's ICP only where it departs from the prediction by more than 3 kiss-icp
          adaptive thresholds (`fallback.seed_icp_beyond_thresholds: 3.0`, in kiss-icp's model error): within the 3 thresholds
          kiss-icp matches, ICP from the prediction reaches the same correspondences (set from that window, not tuned). `null`
          lets every accepted estimate seed ICP. Each cell is every seed / the default.
        configs:
          - {name: every_frame.yaml, text: "odometry: {rienet_schedule: every_frame}"}
          - {name: every_frame16.yaml, text: "{data: {synthetic: {beams: 16, azimuth_steps: 1000}}, odometry: {rienet_schedule: every_frame}}"}
          - {name: every_seed.yaml, text: "odometry: {rienet_schedule: every_frame, fallback: {seed_icp_beyond_thresholds: null}}"}
          - name: every_seed16.yaml
            text: "{data: {synthetic: {beams: 16, azimuth_steps: 1000}}, odometry: {rienet_schedule: every_frame, fallback: {seed_icp_beyond_thresholds: null}}}"
        commands:
          - >-
            python tools/bench_odometry.py synthetic/00 synthetic/05 synthetic/06 synthetic/07 synthetic/08
            synthetic/09 synthetic/10 --path-from ../shared/data/kitti-gt-poses --methods rienet
            --config {out}/every_seed.yaml --output {out}/every_seed
          - >-
            python tools/bench_odometry.py synthetic/00 synthetic/05 synthetic/06 synthetic/07 synthetic/08
            synthetic/09 synthetic/10 --path-from ../shared/data/kitti-gt-poses --methods rienet
            --config {out}/every_frame.yaml --output {out}/default
          - python tools/bench_odometry.py synthetic/town --methods rienet --config {out}/every_seed.yaml --output {out}/every_seed_town
          - python tools/bench_odometry.py synthetic/town --methods rienet --config {out}/every_frame.yaml --output {out}/default_town
          - python tools/bench_odometry.py synthetic/town16 --methods rienet --config {out}/every_seed16.yaml --output {out}/every_seed_town16
          - python tools/bench_odometry.py synthetic/town16 --methods rienet --config {out}/every_frame16.yaml --output {out}/default_town16
        table:
          source: odometry
          labels: [sequence]
          columns:
            - {header: "t_rel [%]", cell: "{every.kitti_t_rel_pct:.4g} / {gate.kitti_t_rel_pct:.4g}"}
            - {header: "r_rel [deg/100 m]", cell: "{every.kitti_r_rel_deg_per_100m:.4g} / {gate.kitti_r_rel_deg_per_100m:.4g}"}
            - {header: "ATE [m]", cell: "{every.ate_rmse_m:.4g} / {gate.ate_rmse_m:.4g}"}
            - {header: "end error [m]", cell: "{every.end_error_m:.4g} / {gate.end_error_m:.4g}"}
            - {header: "RPE rot [deg]", cell: "{every.rpe_rot_deg:.4g} / {gate.rpe_rot_deg:.4g}"}
            - {header: "RPE trans [m]", cell: "{every.rpe_trans_m:.4g} / {gate.rpe_trans_m:.4g}"}
            - {header: ICP seeds, cell: "{every.icp_seeded_by_rienet} / {gate.icp_seeded_by_rienet}"}
            - {header: loop closures, cell: "{every.loop_closures} / {gate.loop_closures}"}
          rows:
            - {labels: [synthetic/00], files: {every: every_seed/odometry.json, gate: default/odometry.json}, sequence: synthetic/00, method: rienet}
            - {labels: [synthetic/05], files: {every: every_seed/odometry.json, gate: default/odometry.json}, sequence: synthetic/05, method: rienet}
            - {labels: [synthetic/06], files: {every: every_seed/odometry.json, gate: default/odometry.json}, sequence: synthetic/06, method: rienet}
            - {labels: [synthetic/07], files: {every: every_seed/odometry.json, gate: default/odometry.json}, sequence: synthetic/07, method: rienet}
            - {labels: [synthetic/08], files: {every: every_seed/odometry.json, gate: default/odometry.json}, sequence: synthetic/08, method: rienet}
            - {labels: [synthetic/09], files: {every: every_seed/odometry.json, gate: default/odometry.json}, sequence: synthetic/09, method: rienet}
            - {labels: [synthetic/10], files: {every: every_seed/odometry.json, gate: default/odometry.json}, sequence: synthetic/10, method: rienet}
            - {labels: [synthetic/town], files: {every: every_seed_town/odometry.json, gate: default_town/odometry.json}, method: rienet}
            - {labels: [synthetic/town16], files: {every: every_seed_town16/odometry.json, gate: default_town16/odometry.json}, method: rienet}
        notes: |
          t_rel falls on five of the nine sequences, rises on three and is unchanged on the town. On KITTI 01 every seed gives
          RPE 0.04778° / 3.834 cm against kiss-icp's 0.04773° / 3.821 cm, which the default matches exactly (above).
          synthetic/08's ATE doubles with the same 27 closures while its per-frame figures and t_rel stay: which of two chains,
          each an independent draw of the same ICP noise, the closures correct best is not a property of the gate.

      - name: ablation-consistency-check
        title: Loop closures checked against each other
        intro: |
          `mapping.loop_closure.consistency_check` composes each verified closure with the closures of the same revisit already
          in the graph (both ends within 40 frames) around their cycle, through the odometry between their ends. The discrepancy
          must stay within 0.15 m and 0.3° plus one standard deviation of that odometry, from the odometry factors' covariances.
          Of closures that disagree the largest agreeing set stays in the graph. synthetic/08, whose two wrong closures
          (revisits in the opposite direction) pass every registration gate:
        configs:
          - {name: every_frame.yaml, text: "odometry: {rienet_schedule: every_frame}"}
          - {name: no_check.yaml, text: "{odometry: {rienet_schedule: every_frame}, mapping: {loop_closure: {consistency_check: false}}}"}
        commands:
          - python tools/bench_odometry.py synthetic/08 --path-from ../shared/data/kitti-gt-poses --methods rienet --config {out}/no_check.yaml --output {out}/off
          - python tools/bench_odometry.py synthetic/08 --path-from ../shared/data/kitti-gt-poses --methods rienet --config {out}/every_frame.yaml --output {out}/default
        table:
          source: odometry
          labels: [synthetic/08]
          columns:
            - {header: closures in the graph, cell: "{loop_closures}"}
            - {header: withdrawn, cell: "{loop_closures_withdrawn}"}
            - {header: "t_rel [%]", cell: "{kitti_t_rel_pct:.4g}"}
            - {header: "ATE [m]", cell: "{ate_rmse_m:.4g}"}
            - {header: largest closure error, cell: "{closure_max_rot_deg:.3f}° / {closure_max_trans_cm:.2g} cm"}
            - {header: closures' mean Mahalanobis², cell: "{closure_mean_mahalanobis2:.3g}"}
          rows:
            - {labels: ["`consistency_check: false`"], file: off/odometry.json, method: rienet}
            - {labels: [default], file: default/odometry.json, method: rienet}
        notes: |
          The check withdraws exactly the two wrong closures: 247 → 1631 (49 cm off) disagrees with its three neighbours by
          0.48–0.49 m (bounds 0.29–0.46 m), 232 → 1659 (0.84° off) with all three it is compared against. Squared Mahalanobis
          errors average 6 when covariances are right.

      - name: ablation-startup
        title: Odometry covariances while a start settles
        intro: |
          A start at speed has a zero-motion first prediction, so its first frames' odometry is off by far more than its
          registration covariance says. Until ICP's correction to the prediction has been at most 0.1 m on 5 frames in a row
          (`odometry.startup`), each odometry factor's covariance is raised by that correction squared on every axis. Loop
          closure off; the figures are from `odometry_factors.csv` (6 is the calibrated Mahalanobis²).
        configs:
          - {name: every_frame.yaml, text: "odometry: {rienet_schedule: every_frame}"}
          - {name: startup_off.yaml, text: "odometry: {rienet_schedule: every_frame, startup: {enabled: false}}"}
        commands:
          - >-
            python tools/bench_odometry.py synthetic/05 synthetic/06 synthetic/08
            --path-from ../shared/data/kitti-gt-poses --frames 0:400 --methods rienet-no-loop-closure
            --config {out}/startup_off.yaml --output {out}/off
          - >-
            python tools/bench_odometry.py synthetic/05 synthetic/06 synthetic/08
            --path-from ../shared/data/kitti-gt-poses --frames 0:400 --methods rienet-no-loop-closure
            --config {out}/every_frame.yaml --output {out}/on
          - python tools/bench_odometry.py kitti/01 --data-root ../shared/data/kitti --methods rienet-no-loop-closure --config {out}/startup_off.yaml --output {out}/off_kitti01
          - python tools/bench_odometry.py kitti/01 --data-root ../shared/data/kitti --methods rienet-no-loop-closure --config {out}/every_frame.yaml --output {out}/on_kitti01
        static: |
          | sequence | start-up frames | their mean Mahalanobis² (max), off → on | translation error RMS [m] | translation sigma RMS off → on [m] | rotation error RMS [deg] | rotation sigma RMS off → on [deg] | frames after, mean Mahalanobis² |
          |---|---|---|---|---|---|---|---|
          | synthetic/05 | 1-19 | 18.1 (52) → 1.1 (4) | 0.191 | 0.034 → 0.281 | 0.108 | 0.048 → 0.285 | 2.71 (50-399) |
          | synthetic/06 | 1-8 | 19.1 (115) → 1.2 (3) | 0.079 | 0.019 → 0.368 | 0.027 | 0.027 → 0.032 | 1.56 (50-399) |
          | synthetic/08 | 1-31 | 74.2 (392) → 2.4 (17) | 0.199 | 0.140 → 0.268 | 0.699 | 1.181 → 1.465 | 3.03 (50-399) |
          | KITTI 01 | 1-14 | 25.0 (150) → 0.39 (0.9) | – | – | – | – | 7.15 (15-39) |
        notes: |
          With the term the start-up factors are as calibrated as the later ones, or more conservative; over all 39 KITTI 01
          factors the mean Mahalanobis² falls from 13.6 to 4.73. Without loop closures the poses are the same either way. With
          them, the raised covariances keep the consistency check from taking right closures whose old end lies in the first
          frames for inconsistent ones: synthetic/06 keeps its closure 0 → 832.

      - name: ablation-motion-prior
        title: A smooth-motion prior in the pose graph (opt-in)
        intro: |
          `mapping.pose_graph.motion_prior` adds a factor on every four consecutive poses (the change of acceleration, sigmas
          from the KITTI ground-truth paths) to the final batch optimisation, and gives the odometry factors a running geometric
          average of the registration covariances. It halves the per-frame translation error but raises the KITTI drift on the
          long synthetic paths, so it is off by default.
        configs:
          - {name: every_frame.yaml, text: "odometry: {rienet_schedule: every_frame}"}
          - {name: every_frame16.yaml, text: "{data: {synthetic: {beams: 16, azimuth_steps: 1000}}, odometry: {rienet_schedule: every_frame}}"}
          - {name: prior.yaml, text: "{odometry: {rienet_schedule: every_frame}, mapping: {pose_graph: {motion_prior: {enabled: true}}}}"}
          - name: prior16.yaml
            text: "{data: {synthetic: {beams: 16, azimuth_steps: 1000}}, odometry: {rienet_schedule: every_frame}, mapping: {pose_graph: {motion_prior: {enabled: true}}}}"
        commands:
          - python tools/bench_odometry.py synthetic/00 synthetic/08 --path-from ../shared/data/kitti-gt-poses --methods rienet --config {out}/every_frame.yaml --output {out}/paths
          - python tools/bench_odometry.py synthetic/00 synthetic/08 --path-from ../shared/data/kitti-gt-poses --methods rienet --config {out}/prior.yaml --output {out}/paths_prior
          - python tools/bench_odometry.py synthetic/town --methods rienet --config {out}/every_frame.yaml --output {out}/town
          - python tools/bench_odometry.py synthetic/town --methods rienet --config {out}/prior.yaml --output {out}/town_prior
          - python tools/bench_odometry.py synthetic/town16 --config {out}/every_frame16.yaml --methods rienet --output {out}/town16
          - python tools/bench_odometry.py synthetic/town16 --config {out}/prior16.yaml --methods rienet --output {out}/town16_prior
          - python tools/bench_odometry.py kitti/01 --data-root ../shared/data/kitti --methods rienet --repeat 5 --config {out}/every_frame.yaml --output {out}/kitti01
          - python tools/bench_odometry.py kitti/01 --data-root ../shared/data/kitti --methods rienet --repeat 5 --config {out}/prior.yaml --output {out}/kitti01_prior
        table:
          source: odometry
          labels: [sequence, pipeline]
          columns: &prior_columns
            - {header: "t_rel [%]", cell: "{kitti_t_rel_pct:.4g}"}
            - {header: "r_rel [deg/100 m]", cell: "{kitti_r_rel_deg_per_100m:.4g}"}
            - {header: "ATE [m]", cell: "{ate_rmse_m:.4g}"}
            - {header: "end error [m]", cell: "{end_error_m:.4g}"}
            - {header: "RPE rot [deg]", cell: "{rpe_rot_deg:.4g}"}
            - {header: "RPE trans [m]", cell: "{rpe_trans_m:.4g}"}
          rows:
            - {labels: [synthetic/08, without the prior], file: paths/odometry.json, sequence: synthetic/08, method: rienet}
            - {labels: [synthetic/08, prior], file: paths_prior/odometry.json, sequence: synthetic/08, method: rienet}
            - {labels: [synthetic/00, without the prior], file: paths/odometry.json, sequence: synthetic/00, method: rienet}
            - {labels: [synthetic/00, prior], file: paths_prior/odometry.json, sequence: synthetic/00, method: rienet}
            - {labels: [synthetic/town, without the prior], file: town/odometry.json, method: rienet}
            - {labels: [synthetic/town, prior], file: town_prior/odometry.json, method: rienet}
            - {labels: [synthetic/town16, without the prior], file: town16/odometry.json, method: rienet}
            - {labels: [synthetic/town16, prior], file: town16_prior/odometry.json, method: rienet}
            - {labels: [KITTI 01, without the prior], file: kitti01/odometry.json, method: rienet}
            - {labels: [KITTI 01, prior], file: kitti01_prior/odometry.json, method: rienet}
        notes: |
          On KITTI 01 the prior's translation RPE is 1.56 cm against kiss-icp's 3.82 cm (paired −2.26 ± 0.28 cm), and its
          rotation RPE +0.0002 ± 0.0020° from kiss-icp's: a tenth of its standard error. On synthetic/08 the prior gives the
          lowest per-frame rotation error but raises t_rel and ATE; on synthetic/00 it raises both with the same 139 closures.

      - name: ablation-speed
        title: Speed options on the city scans
        intro: |
          The city `every_frame` command of "The front ends frame by frame" with one option each: half of RIENet's points (the same weights;
          accuracy not evaluated), no frame-to-keyframe matches, and OpenMP thread settings. Quiet CPU, one command at a time.
        configs:
          - {name: every_frame.yaml, text: "odometry: {rienet_schedule: every_frame}"}
          - {name: points1024.yaml, text: "{odometry: {rienet_schedule: every_frame}, registration: {num_points: 1024}}"}
        commands:
          - python tools/bench_speed.py ../shared/data/kitti-raw-2011_09_26/velodyne --config {out}/every_frame.yaml --json {out}/default.json
          - python tools/bench_speed.py ../shared/data/kitti-raw-2011_09_26/velodyne --config {out}/points1024.yaml --json {out}/points1024.json
          - python tools/bench_speed.py ../shared/data/kitti-raw-2011_09_26/velodyne --config {out}/every_frame.yaml --no-keyframes --json {out}/no_keyframes.json
          - env OMP_WAIT_POLICY=ACTIVE python tools/bench_speed.py ../shared/data/kitti-raw-2011_09_26/velodyne --config {out}/every_frame.yaml --json {out}/omp_active.json
          - env OMP_WAIT_POLICY=PASSIVE python tools/bench_speed.py ../shared/data/kitti-raw-2011_09_26/velodyne --config {out}/every_frame.yaml --json {out}/omp_passive.json
          - env GOMP_SPINCOUNT=0 python tools/bench_speed.py ../shared/data/kitti-raw-2011_09_26/velodyne --config {out}/every_frame.yaml --json {out}/spin0.json
          - env GOMP_SPINCOUNT=10000 python tools/bench_speed.py ../shared/data/kitti-raw-2011_09_26/velodyne --config {out}/every_frame.yaml --json {out}/spin10000.json
          - env OMP_NUM_THREADS=1 python tools/bench_speed.py ../shared/data/kitti-raw-2011_09_26/velodyne --config {out}/every_frame.yaml --json {out}/threads1.json
        table:
          source: frontend-speed
          labels: [option]
          columns:
            - {header: "kiss-icp [ms/frame]", cell: "{baseline_range}"}
            - {header: "rienet [ms/frame]", cell: "{candidate_range}"}
            - {header: rienet / kiss-icp (rounds), cell: "{ratio:.3f} ({ratio_range})"}
          rows:
            - {labels: [default], file: default.json}
            - {labels: ["`registration.num_points: 1024`"], file: points1024.json}
            - {labels: ["`--no-keyframes`"], file: no_keyframes.json}
            - {labels: ["`OMP_WAIT_POLICY=ACTIVE`"], file: omp_active.json}
            - {labels: ["`OMP_WAIT_POLICY=PASSIVE`"], file: omp_passive.json}
            - {labels: ["`GOMP_SPINCOUNT=0`"], file: spin0.json}
            - {labels: ["`GOMP_SPINCOUNT=10000`"], file: spin10000.json}
            - {labels: ["`OMP_NUM_THREADS=1`"], file: threads1.json}
        notes: |
          Half the points saves ~10 ms of the ~34 ms above kiss-icp (2.08×); no keyframe matches, 0.1. `ACTIVE` slows both front
          ends (torch's spinning threads take ICP's cores); threads that sleep at once make ICP faster and the network slower.
          No thread setting beats the default.
