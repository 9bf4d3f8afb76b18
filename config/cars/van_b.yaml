# Evaluation car 'van_b': a van. Keys: sitl/cars/car.py CarSpec (metres, heights above ground, RGB 0..1).
style: van
length_m: 5.555
width_m: 1.954
height_m: 2.303
belt_height_m: 1.089
ground_clearance_m: 0.178
hood_length_m: 0.773
trunk_length_m: 0.0
windshield_run_m: 0.441
rear_window_run_m: 0.049
cabin_width_m: 1.849
pillar_m: 0.077
bumper_depth_m: 0.047
wheel_radius_m: 0.329
wheel_width_m: 0.204
track_m: 1.788
wheelbase_m: 4.119
axle_offset_m: -0.031
headlight_width_m: 0.25
headlight_height_m: 0.122
headlight_inset_m: 0.262
headlight_z_m: 0.922
taillight_width_m: 0.211
taillight_height_m: 0.108
taillight_inset_m: 0.158
taillight_z_m: 0.941
mirror_width_m: 0.206
mirror_height_m: 0.119
mirror_depth_m: 0.065
mirror_stalk_m: 0.048
mirror_setback_m: 0.162
body_rgb: [0.15, 0.45, 0.7]
window_rgb: [0.183, 0.187, 0.15]
wheel_rgb: [0.076, 0.076, 0.076]
hub_rgb: [0.47, 0.47, 0.47]
headlight_rgb: [0.864, 0.924, 0.769]
taillight_rgb: [0.633, 0.014, 0.026]
mirror_rgb: [0.08, 0.08, 0.08]
