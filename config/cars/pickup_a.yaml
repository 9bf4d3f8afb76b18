# Evaluation car 'pickup_a': a pickup. Keys: sitl/cars/car.py CarSpec (metres, heights above ground, RGB 0..1).
style: pickup
length_m: 5.056
width_m: 1.873
height_m: 1.779
belt_height_m: 1.242
ground_clearance_m: 0.257
hood_length_m: 1.5
trunk_length_m: 1.848
windshield_run_m: 0.484
rear_window_run_m: 0.032
cabin_width_m: 1.734
pillar_m: 0.07
bumper_depth_m: 0.065
wheel_radius_m: 0.403
wheel_width_m: 0.197
track_m: 1.722
wheelbase_m: 3.014
axle_offset_m: 0.126
headlight_width_m: 0.328
headlight_height_m: 0.087
headlight_inset_m: 0.254
headlight_z_m: 1.08
taillight_width_m: 0.3
taillight_height_m: 0.17
taillight_inset_m: 0.245
taillight_z_m: 1.116
mirror_width_m: 0.193
mirror_height_m: 0.112
mirror_depth_m: 0.065
mirror_stalk_m: 0.08
mirror_setback_m: 0.202
body_rgb: [0.55, 0.08, 0.05]
window_rgb: [0.198, 0.244, 0.134]
wheel_rgb: [0.044, 0.044, 0.044]
hub_rgb: [0.32, 0.32, 0.32]
headlight_rgb: [0.897, 0.87, 0.822]
taillight_rgb: [0.877, 0.084, 0.07]
mirror_rgb: [0.08, 0.08, 0.08]
