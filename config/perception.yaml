# CNN perception (perception/config.py documents every key). Network input sizes travel in the
# checkpoints; see perception/models/factory.py for the two architectures.
arch: lite              # lite: the CPU real-time default; paper: the published networks (a GPU)
weights_dir: weights/{arch}   # keypoints.pt, car_segmenter.pt, part_segmenter.pt
torch_threads: 1        # measured here (2 shared cores, load 6-9): lite 112 ms/iteration at 1 thread,
                        # 1268 ms at 2 (OpenMP threads spin against the other processes; 213 ms with
                        # OMP_WAIT_POLICY=PASSIVE). Use 2 only on cores the perception worker owns.
backend: onnxruntime    # torch | onnxruntime (perception/backends.py; torch: the reference, training's path).
                        # Measured (`mavinspect bench perception --data D --iterations 200 --backends torch
                        # onnxruntime`, interleaved, 640x480, 1 thread, load 10-12, D: 20 rendered sedan/coupe
                        # views): median 78.3 / 98.7 ms torch, 58.5 / 75.0 ms onnxruntime in two runs (1.34x /
                        # 1.32x; CPU 48.0 / 47.5 vs 37.0 / 36.9 ms); the same masks, keypoints within 2e-4 px.
                        # First load exports the networks (~6 s) to weights/{arch}/*/onnx/ (cached by hash).
category_file: null     # null: config/categories/car.yaml
crop:
  pad_frac: 0.1
  min_car_px: 20
instances:
  min_keypoint_conf: 0.3
  min_component_px: 12
  max_match_dist_frac: 0.25
  conf_cost_frac: 0.25   # of two keypoints on one component the surer wins (perception/config.py)
  doubt_sibling_keypoints: true   # a keypoint on another instance of its part (a hidden wheel) -> conf 0
  # Mirror masks opened by a disc of 0.4 x their largest inscribed radius (perception/mask_shape.py): the
  # segmenters leak a band along the car's shoulder line beside a mirror, and the drone stopped on that
  # mask too far out (24 random cars: 13 mirror_l captures at 0.53-0.72 % true area for 1 %). Measured
  # (lockstep CNN, left side only, 10 random cars of `--random-cars 24 --seed 2000`, 8 of them its
  # mirror_l misses): mirror_l 4/10 -> 7/10, every capture's true area closer to the target (+0.02 to
  # +0.16 %); close-ups of the 12 cars: mirror IoU 0.535 -> 0.534, median mask/true area 1.15 -> 1.05.
  # Not for headlights: their thin ends go (close-up IoU 0.705 -> 0.691 with them at 0.4).
  # Off (0.0) since focus windows take back what the car crop spilled (focus.own_part): the band was the
  # crop's, and opening the window's own mask then cuts the mirror itself. With own_part, on 87 captured
  # mirror frames re-run alone: mask area within 25 % of the truth 90 % at 0.4 -> 93 % at 0.0 (right
  # mirrors median mask/true 0.95 -> 0.99); held-out close-ups (dataset synth --count 300 --seed 47,
  # 640x480, mirrors at 0.35-1.2 m): mirror IoU 0.564 -> 0.582, median mask/true 0.92 -> 1.00.
  thin_part_frac: 0.0
  thin_parts: [mirror_l, mirror_r]
# Stage 2 again on full-resolution windows around small parts' keypoints (the category's
# small_parts, or focus.keypoints) when the car crop shrinks
# the frame at least 2x (perception/focus.py); a window decides only its own part. 1.2 m from a coupe's
# mirror_l, a CNN flight's frame has 0 mirror pixels without windows, 32 with 192 px windows.
# own_part: the window also removes the part where the car crop put it and the window does not (on 87
# captured mirror frames, mask area within 25 % of the truth 72 -> 90 %; perception/focus.py).
focus:
  enabled: true
  min_conf: 0.5
  min_downscale: 2.0
  window_px: 192
  max_windows: 2
  own_part: true
fusion:
  enabled: true
  size_px: [320, 240]
  p_min: 0.02
  dis_preset: ultrafast
  max_median_flow_frac: 0.15
  max_hole_frac: 0.5
  scene_change_grey: 20.0   # correct warps measured ~2-3, unrelated textures ~36
  # The warped previous belief counts w = prior_weight x exp(-(e / photo_sigma)^2) in eq. 10
  # (e: mean |RGB difference| of the warped previous image at the pixel). Measured (lite weights,
  # 24 held-out sequences x 20 frames at 30 fps, mean part IoU fused - unfused, 95% bootstrap over
  # sequences): 1.0 / 0 (eq. 10 as printed) -0.010 (taillight 0.644 -> 0.581: the misaligned,
  # saturated body prior eats small parts); prior_weight 0.4 with photo_sigma 0 +0.002 / -0.001;
  # 0.5 / 10 +0.005 [+0.003, +0.008] on eval_seq (seed 7) and +0.004 [+0.001, +0.006] on a second
  # set (seed 8).
  # Around it (first set / second set): prior_weight 0.4 +0.004 / +0.004, 0.6 +0.005 / +0.004;
  # photo_sigma 6 +0.004 / +0.003, 15 +0.005 / +0.004; p_min 0.01 or 0.05 the same; photo_sigma 10
  # with prior_weight 1.0 +0.003 / +0.004 but [-0.005, +0.013] (taillight 0.644 -> 0.615).
  prior_weight: 0.5
  photo_sigma: 10.0
# Found masks' area over the true area (median; perception/config.py area_ratio): Part-IBVS aims at
# A* x ratio of mask, so the true area comes to A*. Measured for the shipped weights on close-ups of
# 37 held-out random cars (never the evaluation cars): `mavinspect dataset synth --out D --count 640
# --seed 21 --width 320 --height 240 --closeup-fraction 1 --closeup-keypoints headlight_l headlight_r
# taillight_l taillight_r mirror_l mirror_r wheel_lf wheel_rf wheel_lb wheel_rb --closeup-distance-m
# 0.4 1.0` then `mavinspect eval-perception --data D --out F --fusion off` (per_part_area_ratio):
# headlight 0.93 (quartiles 0.84-1.01, 121 found); wheel 1.01, taillight 0.97, mirror 0.99 (0.73-1.21)
# are left at 1.
area_ratio: {headlight: 0.93}
