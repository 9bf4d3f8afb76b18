"""The category file (config/category.py): the car's faces and small parts are data, checked on load."""

from __future__ import annotations

import dataclasses

import pytest

from config.category import car_category


def test_the_car_category_names_its_hull_faces_and_small_parts():
    c = car_category()
    assert set(c.faces) == {"front", "back", "left", "right"}
    assert c.faces["right"] == ("mirror_r", "wheel_rf", "wheel_rb")
    assert {"mirror_l", "headlight_r"} <= set(c.small_parts) and not any(n.startswith("wheel") for n in c.small_parts)


@pytest.mark.parametrize("change, message", [
    ({"faces": {"top": ("mirror_l",)}}, "faces: unknown face 'top'"),
    ({"faces": {"left": ("mirror_x",)}}, "faces: left: unknown keypoint(s) ['mirror_x']"),
    ({"small_parts": ("wheel_xx",)}, "small_parts: unknown keypoint(s) ['wheel_xx']"),
])
def test_a_face_or_small_part_naming_no_keypoint_is_refused(change, message):
    with pytest.raises(ValueError) as err:
        dataclasses.replace(car_category(), **change)
    assert message in str(err.value)
