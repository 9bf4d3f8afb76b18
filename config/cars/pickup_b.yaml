# Evaluation car 'pickup_b': a pickup. Keys: sitl/cars/car.py CarSpec (metres, heights above ground, RGB 0..1).
style: pickup
length_m: 5.05
width_m: 1.881
height_m: 1.81
belt_height_m: 1.287
ground_clearance_m: 0.245
hood_length_m: 1.376
trunk_length_m: 2.08
windshield_run_m: 0.613
rear_window_run_m: 0.043
cabin_width_m: 1.691
pillar_m: 0.083
bumper_depth_m: 0.016
wheel_radius_m: 0.363
wheel_width_m: 0.207
track_m: 1.701
wheelbase_m: 2.904
axle_offset_m: 0.118
headlight_width_m: 0.285
headlight_height_m: 0.099
headlight_inset_m: 0.278
headlight_z_m: 1.142
taillight_width_m: 0.224
taillight_height_m: 0.166
taillight_inset_m: 0.215
taillight_z_m: 1.154
mirror_width_m: 0.168
mirror_height_m: 0.108
mirror_depth_m: 0.061
mirror_stalk_m: 0.028
mirror_setback_m: 0.21
body_rgb: [0.3, 0.35, 0.2]
window_rgb: [0.162, 0.211, 0.107]
wheel_rgb: [0.099, 0.099, 0.099]
hub_rgb: [0.45, 0.45, 0.45]
headlight_rgb: [0.92, 0.996, 0.835]
taillight_rgb: [0.906, 0.081, 0.069]
mirror_rgb: [0.3, 0.35, 0.2]
