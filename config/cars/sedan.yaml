# Evaluation car 'sedan': a sedan. Keys: sitl/cars/car.py CarSpec (metres, heights above ground, RGB 0..1).
style: sedan
length_m: 4.303
width_m: 1.81
height_m: 1.464
belt_height_m: 0.844
ground_clearance_m: 0.129
hood_length_m: 1.201
trunk_length_m: 0.754
windshield_run_m: 0.625
rear_window_run_m: 0.718
cabin_width_m: 1.623
pillar_m: 0.059
bumper_depth_m: 0.08
wheel_radius_m: 0.325
wheel_width_m: 0.181
track_m: 1.678
wheelbase_m: 2.588
axle_offset_m: 0.0
headlight_width_m: 0.301
headlight_height_m: 0.135
headlight_inset_m: 0.277
headlight_z_m: 0.735
taillight_width_m: 0.242
taillight_height_m: 0.13
taillight_inset_m: 0.193
taillight_z_m: 0.723
mirror_width_m: 0.127
mirror_height_m: 0.125
mirror_depth_m: 0.067
mirror_stalk_m: 0.029
mirror_setback_m: 0.228
body_rgb: [0.1, 0.22, 0.55]
window_rgb: [0.064, 0.228, 0.104]
wheel_rgb: [0.033, 0.033, 0.033]
hub_rgb: [0.46, 0.46, 0.46]
headlight_rgb: [0.88, 0.902, 0.841]
taillight_rgb: [0.917, 0.105, 0.041]
mirror_rgb: [0.1, 0.22, 0.55]
