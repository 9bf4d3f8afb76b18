# Evaluation car 'coupe': a sedan. Keys: sitl/cars/car.py CarSpec (metres, heights above ground, RGB 0..1).
style: sedan
length_m: 4.763
width_m: 1.839
height_m: 1.33
belt_height_m: 0.938
ground_clearance_m: 0.139
hood_length_m: 1.085
trunk_length_m: 0.65
windshield_run_m: 0.95
rear_window_run_m: 0.95
cabin_width_m: 1.566
pillar_m: 0.063
bumper_depth_m: 0.002
wheel_radius_m: 0.304
wheel_width_m: 0.195
track_m: 1.664
wheelbase_m: 3.217
axle_offset_m: 0.02
headlight_width_m: 0.231
headlight_height_m: 0.075
headlight_inset_m: 0.24
headlight_z_m: 0.861
taillight_width_m: 0.281
taillight_height_m: 0.104
taillight_inset_m: 0.203
taillight_z_m: 0.763
mirror_width_m: 0.155
mirror_height_m: 0.081
mirror_depth_m: 0.06
mirror_stalk_m: 0.04
mirror_setback_m: 0.213
body_rgb: [0.9, 0.45, 0.05]
window_rgb: [0.16, 0.151, 0.054]
wheel_rgb: [0.115, 0.115, 0.115]
hub_rgb: [0.62, 0.62, 0.62]
headlight_rgb: [0.912, 0.964, 0.769]
taillight_rgb: [0.613, 0.054, 0.097]
mirror_rgb: [0.9, 0.45, 0.05]
