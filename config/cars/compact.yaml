# Evaluation car 'compact': a hatchback. Keys: sitl/cars/car.py CarSpec (metres, heights above ground, RGB 0..1).
style: hatchback
length_m: 3.55
width_m: 1.765
height_m: 1.438
belt_height_m: 0.939
ground_clearance_m: 0.162
hood_length_m: 0.724
trunk_length_m: 0.051
windshield_run_m: 0.583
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
headlight_z_m: 0.812
taillight_width_m: 0.152
taillight_height_m: 0.087
taillight_inset_m: 0.181
taillight_z_m: 0.759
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
