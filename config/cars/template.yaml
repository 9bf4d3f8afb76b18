# The template car: a mid-size sedan (the pose-induction reference). Keys: sitl/cars/car.py CarSpec.
# Metres; heights above the ground; colours RGB 0..1.
style: sedan
length_m: 4.7
width_m: 1.82
height_m: 1.45
belt_height_m: 0.92
ground_clearance_m: 0.15
hood_length_m: 1.1
trunk_length_m: 0.9
windshield_run_m: 0.75
rear_window_run_m: 0.6
cabin_width_m: 1.6
pillar_m: 0.07
bumper_depth_m: 0.06
wheel_radius_m: 0.33
wheel_width_m: 0.22
track_m: 1.62
wheelbase_m: 2.78
axle_offset_m: 0.05
headlight_width_m: 0.3
headlight_height_m: 0.11
headlight_inset_m: 0.25
headlight_z_m: 0.74
taillight_width_m: 0.28
taillight_height_m: 0.12
taillight_inset_m: 0.2
taillight_z_m: 0.8
mirror_width_m: 0.17
mirror_height_m: 0.11
mirror_depth_m: 0.07
mirror_stalk_m: 0.05
mirror_setback_m: 0.22
body_rgb: [0.62, 0.05, 0.06]
window_rgb: [0.08, 0.12, 0.16]
wheel_rgb: [0.06, 0.06, 0.06]
hub_rgb: [0.56, 0.56, 0.56]
headlight_rgb: [0.95, 0.95, 0.85]
taillight_rgb: [0.8, 0.05, 0.05]
mirror_rgb: [0.62, 0.05, 0.06]
