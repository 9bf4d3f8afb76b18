"""The mission bench itself (tests/mission_bench.py): its scene and its synthetic masks are what the mission tests assume."""

import numpy as np

from control.geometry import wrap_angle
from mission.controllers import optical_heading_rad
from mission_bench import CAMERA, SIDE_BEARING_RAD, T_WORLD_CAR, square_mask, vantage


def test_vantages_look_at_the_car_and_the_start_faces_the_front():
    for side, bearing in SIDE_BEARING_RAD.items():
        T = vantage(bearing)
        to_car = T_WORLD_CAR.t - T.t
        heading = np.arctan2(to_car[1], to_car[0])
        assert abs(wrap_angle(optical_heading_rad(T) - heading)) < 1e-9, side
    # the front vantage is between the start (origin) and the car
    assert np.allclose(vantage(0.0).t[:2], [1.0, 0.0])


def test_square_masks_have_the_asked_area_and_a_centred_centroid():
    for area in (1.0, 2.0, 10.0, 20.0):
        m = square_mask(area)
        assert abs(100.0 * m.mean() - area) / area < 0.1
        v, u = np.nonzero(m)
        assert abs(u.mean() - CAMERA.cx) <= 0.5 and abs(v.mean() - CAMERA.cy) <= 0.5
