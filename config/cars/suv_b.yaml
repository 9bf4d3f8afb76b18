# Evaluation car 'suv_b': a compact crossover SUV (sloped rear). Keys: sitl/cars/car.py CarSpec (metres, heights above ground, RGB 0..1).
style: suv
length_m: 4.25
width_m: 1.827
height_m: 1.66
belt_height_m: 1.02
ground_clearance_m: 0.2
hood_length_m: 0.92
trunk_length_m: 0.089
windshield_run_m: 0.62
rear_window_run_m: 0.3
cabin_width_m: 1.728
pillar_m: 0.063
bumper_depth_m: 0.071
wheel_radius_m: 0.35
wheel_width_m: 0.201
track_m: 1.658
wheelbase_m: 2.6
axle_offset_m: -0.012
headlight_width_m: 0.29
headlight_height_m: 0.114
headlight_inset_m: 0.239
headlight_z_m: 0.92
taillight_width_m: 0.318
taillight_height_m: 0.176
taillight_inset_m: 0.236
taillight_z_m: 0.889
mirror_width_m: 0.189
mirror_height_m: 0.087
mirror_depth_m: 0.084
mirror_stalk_m: 0.023
mirror_setback_m: 0.135
body_rgb: [0.45, 0.1, 0.45]
window_rgb: [0.143, 0.033, 0.097]
wheel_rgb: [0.113, 0.113, 0.113]
hub_rgb: [0.7, 0.7, 0.7]
headlight_rgb: [0.991, 0.959, 0.905]
taillight_rgb: [0.797, 0.045, 0.029]
mirror_rgb: [0.08, 0.08, 0.08]
