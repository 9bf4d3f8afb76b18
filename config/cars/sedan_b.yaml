# Evaluation car 'sedan_b': a sedan. Keys: sitl/cars/car.py CarSpec (metres, heights above ground, RGB 0..1).
style: sedan
length_m: 4.755
width_m: 1.835
height_m: 1.398
belt_height_m: 0.856
ground_clearance_m: 0.159
hood_length_m: 1.206
trunk_length_m: 0.811
windshield_run_m: 0.665
rear_window_run_m: 0.665
cabin_width_m: 1.641
pillar_m: 0.072
bumper_depth_m: 0.085
wheel_radius_m: 0.319
wheel_width_m: 0.185
track_m: 1.68
wheelbase_m: 3.118
axle_offset_m: 0.087
headlight_width_m: 0.277
headlight_height_m: 0.12
headlight_inset_m: 0.273
headlight_z_m: 0.765
taillight_width_m: 0.277
taillight_height_m: 0.152
taillight_inset_m: 0.243
taillight_z_m: 0.727
mirror_width_m: 0.176
mirror_height_m: 0.118
mirror_depth_m: 0.084
mirror_stalk_m: 0.076
mirror_setback_m: 0.234
body_rgb: [0.78, 0.78, 0.8]
window_rgb: [0.176, 0.139, 0.108]
wheel_rgb: [0.046, 0.046, 0.046]
hub_rgb: [0.32, 0.32, 0.32]
headlight_rgb: [0.925, 0.962, 0.835]
taillight_rgb: [0.838, 0.019, 0.117]
mirror_rgb: [0.08, 0.08, 0.08]
