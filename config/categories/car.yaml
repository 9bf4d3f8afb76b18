# The "car" object category: semantic classes, per-pixel instance labels, keypoints.
# Ids are list positions. l/r are the car's own left/right; lf = left front, rb = right back.
# Loaded by sitl.cars.car_parts.load_category(); the mission, datasets and CNNs read it.
classes: [background, body, window, wheel, headlight, taillight, mirror_left, mirror_right]
instances:
  - {name: background, class_name: background}
  - {name: body, class_name: body}
  - {name: window, class_name: window}
  - {name: wheel_lf, class_name: wheel}
  - {name: wheel_rf, class_name: wheel}
  - {name: wheel_lb, class_name: wheel}
  - {name: wheel_rb, class_name: wheel}
  - {name: headlight_l, class_name: headlight}
  - {name: headlight_r, class_name: headlight}
  - {name: taillight_l, class_name: taillight}
  - {name: taillight_r, class_name: taillight}
  - {name: mirror_l, class_name: mirror_left}
  - {name: mirror_r, class_name: mirror_right}
# Wheel keypoints are the wheel centres on the outer face; window keypoints the upper corners.
keypoints:
  - {name: wheel_lf, instance: wheel_lf}
  - {name: wheel_rf, instance: wheel_rf}
  - {name: wheel_lb, instance: wheel_lb}
  - {name: wheel_rb, instance: wheel_rb}
  - {name: headlight_l, instance: headlight_l}
  - {name: headlight_r, instance: headlight_r}
  - {name: taillight_l, instance: taillight_l}
  - {name: taillight_r, instance: taillight_r}
  - {name: mirror_l, instance: mirror_l}
  - {name: mirror_r, instance: mirror_r}
  - {name: windshield_ul, instance: window}
  - {name: windshield_ur, instance: window}
  - {name: rearwindow_ul, instance: window}
  - {name: rearwindow_ur, instance: window}
# The hull's faces and the keypoints on each (the mission fits its hull estimate's faces to them).
faces:
  front: [headlight_l, headlight_r]
  back: [taillight_l, taillight_r]
  left: [mirror_l, wheel_lf, wheel_lb]
  right: [mirror_r, wheel_rf, wheel_rb]
# Parts small in the frame: the CNN segments them again on full-resolution windows.
small_parts: [mirror_l, mirror_r, headlight_l, headlight_r, taillight_l, taillight_r]
