"""ServoIntegral: the Part-IBVS law's integral action (control/servo_task.py)."""

import numpy as np
import pytest

from control.servo_task import ServoIntegral
from control.types import VelocityBodyFrd

DT_S = 0.05


def _settle(integral, disturbance_m_s=0.15, gain_per_s=0.8, steps=600, yaw_rad=0.7):
    """A proportional law toward 0 (world north) against a steady drift: where the drone ends."""
    p = 1.0
    for k in range(steps):
        law = VelocityBodyFrd.from_ned(np.array([-gain_per_s * p, 0.0, 0.0]), yaw_rad, 0.0)
        cmd = law if integral is None else integral.add(law, yaw_rad, k * DT_S)
        p += (cmd.to_ned(yaw_rad)[0] + disturbance_m_s) * DT_S
    return p


def test_integral_action_takes_up_a_steady_drift_a_proportional_law_leaves_as_an_error():
    alone = _settle(None)
    assert alone == pytest.approx(0.15 / 0.8, rel=1e-3)  # the standing error: drift / gain
    assert abs(_settle(ServoIntegral(0.5, 0.3))) < 0.01


def test_the_sum_is_clamped_and_resets():
    i = ServoIntegral(1.0, 0.2)
    cmd = VelocityBodyFrd(1.0, 0.0, 0.0, 0.0)
    for k in range(100):
        out = i.add(cmd, 0.0, k * DT_S)
    assert i.sum_ned[0] == pytest.approx(0.2) and out.forward_m_s == pytest.approx(1.2)
    i.reset()
    assert i.add(cmd, 0.0, 10.0).forward_m_s == pytest.approx(1.0)  # the first call after a reset adds nothing
    assert ServoIntegral(0.0, 0.2).add(cmd, 0.0, 0.0) is cmd  # gain 0: off
