# Evaluation car 'hatchback_b': a hatchback. Keys: sitl/cars/car.py CarSpec (metres, heights above ground, RGB 0..1).
style: hatchback
length_m: 3.992
width_m: 1.799
height_m: 1.448
belt_height_m: 0.901
ground_clearance_m: 0.13
hood_length_m: 0.834
trunk_length_m: 0.044
windshield_run_m: 0.622
rear_window_run_m: 0.283
cabin_width_m: 1.625
pillar_m: 0.056
bumper_depth_m: 0.052
wheel_radius_m: 0.32
wheel_width_m: 0.186
track_m: 1.639
wheelbase_m: 2.619
axle_offset_m: -0.011
headlight_width_m: 0.271
headlight_height_m: 0.132
headlight_inset_m: 0.203
headlight_z_m: 0.802
taillight_width_m: 0.156
taillight_height_m: 0.112
taillight_inset_m: 0.196
taillight_z_m: 0.77
mirror_width_m: 0.164
mirror_height_m: 0.12
mirror_depth_m: 0.084
mirror_stalk_m: 0.049
mirror_setback_m: 0.222
body_rgb: [0.92, 0.92, 0.9]
window_rgb: [0.129, 0.176, 0.161]
wheel_rgb: [0.05, 0.05, 0.05]
hub_rgb: [0.41, 0.41, 0.41]
headlight_rgb: [0.989, 0.929, 0.92]
taillight_rgb: [0.766, 0.061, 0.046]
mirror_rgb: [0.92, 0.92, 0.9]
