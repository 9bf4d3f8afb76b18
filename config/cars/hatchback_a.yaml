# Evaluation car 'hatchback_a': a hatchback. Keys: sitl/cars/car.py CarSpec (metres, heights above ground, RGB 0..1).
style: hatchback
length_m: 4.031
width_m: 1.736
height_m: 1.493
belt_height_m: 0.841
ground_clearance_m: 0.148
hood_length_m: 0.994
trunk_length_m: 0.048
windshield_run_m: 0.554
rear_window_run_m: 0.249
cabin_width_m: 1.502
pillar_m: 0.081
bumper_depth_m: 0.025
wheel_radius_m: 0.318
wheel_width_m: 0.205
track_m: 1.544
wheelbase_m: 2.716
axle_offset_m: -0.028
headlight_width_m: 0.268
headlight_height_m: 0.131
headlight_inset_m: 0.235
headlight_z_m: 0.72
taillight_width_m: 0.222
taillight_height_m: 0.078
taillight_inset_m: 0.231
taillight_z_m: 0.741
mirror_width_m: 0.148
mirror_height_m: 0.104
mirror_depth_m: 0.065
mirror_stalk_m: 0.06
mirror_setback_m: 0.197
body_rgb: [0.85, 0.8, 0.1]
window_rgb: [0.101, 0.068, 0.086]
wheel_rgb: [0.057, 0.057, 0.057]
hub_rgb: [0.51, 0.51, 0.51]
headlight_rgb: [0.994, 0.923, 0.838]
taillight_rgb: [0.826, 0.057, 0.077]
mirror_rgb: [0.08, 0.08, 0.08]
