"""Thin leakage cut off small parts' masks (perception/mask_shape.py)."""

import numpy as np

from perception.mask_shape import cut_thin_parts, open_thin


def mirror_with_wings(h=120, w=200):
    """A 30 x 20 px block (the mirror) with a 4 px band leaking 50 px along an edge on each side."""
    m = np.zeros((h, w), bool)
    m[40:70, 90:110] = True
    m[60:64, 40:160] = True
    return m


def test_the_band_thinner_than_the_part_goes_and_the_part_stays():
    m = mirror_with_wings()
    out = open_thin(m, 0.5)
    assert not out[60:64, 40:80].any() and not out[60:64, 120:160].any()  # the wings
    core = np.zeros_like(m)
    core[40:70, 90:110] = True
    assert out[core].mean() > 0.9 and not (out & ~m).any()  # the block (corners rounded), nothing added


def test_a_compact_part_and_a_part_cut_by_the_frame_edge_are_kept():
    disc = np.hypot(*np.mgrid[-40:40, -40:40]) < 25
    assert (open_thin(disc, 0.5) == disc).mean() > 0.99
    edge = np.zeros((100, 100), bool)
    edge[:, :30] = True  # a part the frame cuts along its left edge
    assert open_thin(edge, 0.5)[:, 0].all()


def test_off_tiny_and_absent_masks_are_left_alone():
    m = mirror_with_wings()
    assert open_thin(m, 0.0) is m
    speck = np.zeros((10, 10), bool)
    speck[5, 5] = True
    assert open_thin(speck, 0.5) is speck  # no core to measure the part by
    labels = np.zeros((120, 200), np.uint8)
    labels[m] = 7
    assert cut_thin_parts(labels, [7, 9], 0.5, fallback=1) == int((m & ~open_thin(m, 0.5)).sum())
    assert (labels == 1).sum() > 0 and set(np.unique(labels)) == {0, 1, 7}
