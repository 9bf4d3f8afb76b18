# How the public PASCAL sets' car labels map onto config/categories/car.yaml (read by
# perception/datasets/pascal.py). Left/right are the car's own (as in both sets' annotations).
pascal_part:            # PASCAL-Part, Annotations_Part/*.mat (Chen et al. 2014)
  object_class: car
  uncovered: body       # car pixels that no part mask covers
  parts:                # part_name (fnmatch pattern) -> our class; an unmatched part name is an error
    frontside: body
    backside: body
    leftside: body
    rightside: body
    roofside: body
    "door_*": body
    fliplate: body      # front licence plate
    bliplate: body      # back licence plate
    "window_*": window
    "wheel_*": wheel
    "headlight_*": headlight
    leftmirror: mirror_left
    rightmirror: mirror_right
pascal3d:               # PASCAL3D+, Annotations/car_pascal/*.mat (Xiang et al. 2014): 12 anchors
  object_class: car
  visible_status: [1]   # anchor status 1 = visible (2 self-occluded, 3 occluded by another object, 4 truncated)
  keypoints:            # their anchor -> our keypoint; ours not named here (the mirrors) are never visible
    left_front_wheel: wheel_lf
    right_front_wheel: wheel_rf
    left_back_wheel: wheel_lb
    right_back_wheel: wheel_rb
    left_front_light: headlight_l
    right_front_light: headlight_r
    left_back_trunk: taillight_l
    right_back_trunk: taillight_r
    upper_left_windshield: windshield_ul
    upper_right_windshield: windshield_ur
    upper_left_rearwindow: rearwindow_ul
    upper_right_rearwindow: rearwindow_ur
