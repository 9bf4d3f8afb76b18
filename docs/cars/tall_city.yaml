# A tall city car with a short hood (3.5 m long, 1.72 m tall, 0.45 m hood): config/cars/compact.yaml with
# length_m, height_m, belt_height_m, hood_length_m, windshield_run_m, headlight_z_m, taillight_z_m and
# ground_clearance_m changed; outside sitl/cars/car.py's random ranges. docs/decisions.md (the depth floor's
# template keypoint): mavinspect eval --perception oracle --cars docs/cars/tall_city.yaml --seed 1 --jobs 1 --out DIR
style: hatchback
length_m: 3.5
width_m: 1.765
height_m: 1.72
belt_height_m: 1.0
ground_clearance_m: 0.15
hood_length_m: 0.45
trunk_length_m: 0.051
windshield_run_m: 0.5
rear_window_run_m: 0.223
cabin_width_m: 1.555
pillar_m: 0.081
bumper_depth_m: 0.017
wheel_radius_m: 0.305
wheel_width_m: 0.192
track_m: 1.632
wheelbase_m: 2.406
axle_offset_m: -0.015
headlight_width_m: 0.347
headlight_height_m: 0.131
headlight_inset_m: 0.306
headlight_z_m: 0.85
taillight_width_m: 0.152
taillight_height_m: 0.087
taillight_inset_m: 0.181
taillight_z_m: 0.85
mirror_width_m: 0.141
mirror_height_m: 0.088
mirror_depth_m: 0.085
mirror_stalk_m: 0.029
mirror_setback_m: 0.221
body_rgb: [0.2, 0.6, 0.25]
window_rgb: [0.199, 0.048, 0.192]
wheel_rgb: [0.065, 0.065, 0.065]
hub_rgb: [0.62, 0.62, 0.62]
headlight_rgb: [0.956, 0.982, 0.797]
taillight_rgb: [0.715, 0.038, 0.102]
mirror_rgb: [0.2, 0.6, 0.25]
