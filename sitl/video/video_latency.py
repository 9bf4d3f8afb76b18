"""Publish -> receive latency of the MJPEG stream (sitl/video/video_server.py), measured on loopback.

Each published image carries a frame counter drawn into its top rows (:func:`draw_counter`); the
receiver reads it back (:func:`read_counter`) and pairs it with its publish time on the same
monotonic clock. ``mavinspect sim bench`` reports the figures (sitl/physics/bench.py); the tests use the counter
to tell frames apart after the JPEG round trip.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from sitl.video.video_server import MjpegServer

COUNTER_BITS = 16


def draw_counter(rgb: np.ndarray, value: int, block_px: int = 16) -> np.ndarray:
    """Write ``value`` into the image's top rows as black/white blocks (in place; returns it).

    Row 0 holds the 16 bits (MSB first, white = 1), row 1 their complement, so a
    decoder can tell a valid pattern from a scene. Needs ``16 * block_px`` of width.
    """
    if not 0 <= value < 2 ** COUNTER_BITS:
        raise ValueError(f"counter value {value} does not fit {COUNTER_BITS} bits")
    if rgb.shape[1] < COUNTER_BITS * block_px or rgb.shape[0] < 2 * block_px:
        raise ValueError(f"image {rgb.shape[1]}x{rgb.shape[0]} too small for {block_px}-px blocks")
    for i in range(COUNTER_BITS):
        bit = (value >> (COUNTER_BITS - 1 - i)) & 1
        x0 = i * block_px
        rgb[:block_px, x0:x0 + block_px] = 255 * bit
        rgb[block_px:2 * block_px, x0:x0 + block_px] = 255 * (1 - bit)
    return rgb


def read_counter(rgb: np.ndarray, block_px: int = 16) -> int | None:
    """Inverse of :func:`draw_counter`; None when the blocks are not a valid pattern."""
    m = block_px // 4  # sample the block's centre, away from JPEG ringing at its edges
    value = 0
    for i in range(COUNTER_BITS):
        x0 = i * block_px
        top = float(rgb[m:block_px - m, x0 + m:x0 + block_px - m].mean())
        bottom = float(rgb[block_px + m:2 * block_px - m, x0 + m:x0 + block_px - m].mean())
        if abs(top - bottom) < 96:
            return None
        value = (value << 1) | int(top > bottom)
    return value


def measure_stream_latency(seconds: float = 5.0, width_px: int = 640, height_px: int = 480,
                           rate_hz: float = 30.0, jpeg_quality: int = 85, seed: int = 0,
                           *, source_factory) -> dict:
    """Publish -> receive latency of the MJPEG stream on loopback, in milliseconds.

    A publisher thread draws a frame counter (:func:`draw_counter`) into noisy
    images at ``rate_hz``; the receiver (by default the app's
    ``OpenCvVideoSource``, the thing a flight uses, passed in as
    ``source_factory(url)`` since sitl does not import app) decodes each frame's
    counter and pairs it with its publish time on the same monotonic clock.
    The images are noise (~230 kB JPEGs at quality 85, the worst case for the codec).

    Measured here (2 shared cores, 640x480, 30 fps, 5 s): median 8-9 ms, p90
    12-17 ms, with OpenCvVideoSource and with MjpegVideoSource alike; JPEG
    encoding takes ~2 ms of it and decoding ~4 ms.
    """
    import asyncio

    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, size=(height_px, width_px, 3), dtype=np.uint8)
    sent_at: dict[int, float] = {}
    with MjpegServer(port=0, jpeg_quality=jpeg_quality) as server:
        stop = threading.Event()
        pub = threading.Thread(target=_publish_counted, name="latency-publisher",
                               args=(server, base, rate_hz, stop, sent_at), daemon=True)
        pub.start()
        try:
            received = asyncio.run(_receive_counted(source_factory(server.url), seconds))
        finally:
            stop.set()
            pub.join()
        stats = server.client_stats()
    return _latency_summary(sent_at, received, seconds, width_px, height_px, rate_hz, stats)


def _publish_counted(server: MjpegServer, base: np.ndarray, rate_hz: float,
                     stop: threading.Event, sent_at: dict[int, float]) -> None:
    period_s = 1.0 / rate_hz
    t0 = time.monotonic()
    n = 0
    while not stop.is_set():
        img = draw_counter(base.copy(), n % 2 ** COUNTER_BITS)
        sent_at[n % 2 ** COUNTER_BITS] = time.monotonic()
        server.publish(img, stamp_s=n * period_s)
        n += 1
        stop.wait(max(0.0, t0 + n * period_s - time.monotonic()))


async def _receive_counted(source, seconds: float) -> list[tuple[int, float]]:
    out: list[tuple[int, float]] = []
    t_end = time.monotonic() + seconds
    async with source:
        async for frame in source:
            now = time.monotonic()
            value = read_counter(frame.image)
            if value is not None:
                out.append((value, now))
            if now >= t_end:
                break
    return out


def _latency_summary(sent_at, received, seconds, width_px, height_px, rate_hz, stats) -> dict:
    lat_ms = np.array([(t - sent_at[v]) * 1e3 for v, t in received if v in sent_at])
    values = [v for v, _ in received]
    in_order = all(b > a for a, b in zip(values, values[1:]))
    missed = (values[-1] - values[0] + 1 - len(values)) if values else 0
    return {
        "width_px": width_px, "height_px": height_px, "rate_hz": rate_hz, "seconds": seconds,
        "frames_published": len(sent_at), "frames_received": len(values),
        "frames_missed": int(missed), "in_order": in_order,
        "median_ms": float(np.median(lat_ms)) if lat_ms.size else float("nan"),
        "p90_ms": float(np.percentile(lat_ms, 90)) if lat_ms.size else float("nan"),
        "max_ms": float(lat_ms.max()) if lat_ms.size else float("nan"),
        "server_dropped": sum(s.frames_dropped for s in stats),
    }
