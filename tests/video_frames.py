"""Video frames for the tests of the video sources and the MJPEG server (tests/integration/test_video.py,
tests/integration/test_video_server.py): small red images, each with its number drawn as a counter
(sitl/video/video_latency.py) so that a test can read back which frame it got and tell RGB from BGR."""

from __future__ import annotations

import numpy as np

from app.video.video import Frame
from sitl.video.video_latency import draw_counter

W, H = 160, 120
RED_RGB = (220, 30, 30)


def red_image(n: int, rng: np.random.Generator) -> np.ndarray:
    """A red image with a little noise (so JPEG has texture) and the counter ``n`` on top."""
    img = np.empty((H, W, 3), np.uint8)
    img[:] = RED_RGB
    img[40:] = np.clip(img[40:].astype(int) + rng.integers(-8, 9, img[40:].shape), 0, 255)
    return draw_counter(img, n, block_px=8)


def frames_list(n: int, seed: int = 0) -> list[Frame]:
    rng = np.random.default_rng(seed)
    return [Frame(red_image(i, rng), 0.1 + i / 30.0, i) for i in range(n)]
