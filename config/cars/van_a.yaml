# Evaluation car 'van_a': a van. Keys: sitl/cars/car.py CarSpec (metres, heights above ground, RGB 0..1).
style: van
length_m: 5.339
width_m: 1.965
height_m: 2.184
belt_height_m: 1.147
ground_clearance_m: 0.171
hood_length_m: 0.711
trunk_length_m: 0.0
windshield_run_m: 0.362
rear_window_run_m: 0.018
cabin_width_m: 1.849
pillar_m: 0.054
bumper_depth_m: 0.005
wheel_radius_m: 0.347
wheel_width_m: 0.182
track_m: 1.84
wheelbase_m: 3.673
axle_offset_m: 0.075
headlight_width_m: 0.181
headlight_height_m: 0.122
headlight_inset_m: 0.141
headlight_z_m: 0.993
taillight_width_m: 0.194
taillight_height_m: 0.111
taillight_inset_m: 0.209
taillight_z_m: 1.018
mirror_width_m: 0.153
mirror_height_m: 0.092
mirror_depth_m: 0.086
mirror_stalk_m: 0.042
mirror_setback_m: 0.138
body_rgb: [0.95, 0.95, 0.95]
window_rgb: [0.154, 0.247, 0.188]
wheel_rgb: [0.095, 0.095, 0.095]
hub_rgb: [0.39, 0.39, 0.39]
headlight_rgb: [0.903, 0.978, 0.884]
taillight_rgb: [0.875, 0.011, 0.074]
mirror_rgb: [0.95, 0.95, 0.95]
