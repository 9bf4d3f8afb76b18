# Evaluation car 'suv_a': a suv. Keys: sitl/cars/car.py CarSpec (metres, heights above ground, RGB 0..1).
style: suv
length_m: 4.539
width_m: 1.904
height_m: 1.812
belt_height_m: 1.145
ground_clearance_m: 0.212
hood_length_m: 0.961
trunk_length_m: 0.052
windshield_run_m: 0.49
rear_window_run_m: 0.151
cabin_width_m: 1.774
pillar_m: 0.078
bumper_depth_m: 0.041
wheel_radius_m: 0.352
wheel_width_m: 0.208
track_m: 1.717
wheelbase_m: 2.856
axle_offset_m: 0.043
headlight_width_m: 0.278
headlight_height_m: 0.092
headlight_inset_m: 0.275
headlight_z_m: 1.021
taillight_width_m: 0.325
taillight_height_m: 0.088
taillight_inset_m: 0.222
taillight_z_m: 0.98
mirror_width_m: 0.205
mirror_height_m: 0.105
mirror_depth_m: 0.068
mirror_stalk_m: 0.058
mirror_setback_m: 0.175
body_rgb: [0.12, 0.12, 0.13]
window_rgb: [0.13, 0.062, 0.243]
wheel_rgb: [0.091, 0.091, 0.091]
hub_rgb: [0.32, 0.32, 0.32]
headlight_rgb: [0.992, 0.983, 0.76]
taillight_rgb: [0.933, 0.026, 0.074]
mirror_rgb: [0.12, 0.12, 0.13]
