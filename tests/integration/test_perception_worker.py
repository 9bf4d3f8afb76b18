"""The perception worker: a spawned, lower-priority child process; the newest frame wins in real time,
every frame in order in lockstep; results keep the frame's capture stamp; failures are clear.

The test perceptions below are module-level so they pickle into the spawned child by reference.
"""

from __future__ import annotations

import asyncio
import functools
import os
import time

import numpy as np
import pytest

from app.drivers.perception_worker import PerceptionUnavailable, PerceptionWorker, check_cnn_weights, cnn_perception
from perception.types import Detections

K = 14


class SlowEcho:
    """Sleeps ``delay_s`` per frame; reports its pid, niceness and the frame's mean grey level."""

    def __init__(self, delay_s: float, fail_on: int | None = None):
        self.delay_s, self.fail_on = delay_s, fail_on

    def process(self, image, stamp_s, frame_index):
        if frame_index == self.fail_on:
            raise RuntimeError(f"cannot see frame {frame_index}")
        time.sleep(self.delay_s)
        h, w = image.shape[:2]
        return Detections(frame_index, stamp_s, (w, h), np.zeros((h, w), np.uint8), np.full((K, 2), np.nan),
                          np.zeros(K), timings_ms={"pid": float(os.getpid()), "nice": float(os.nice(0)),
                                                   "grey": float(image.mean())})

    def close(self):
        pass


def slow_echo(delay_s: float = 0.0, fail_on: int | None = None):
    return SlowEcho(delay_s, fail_on)


def broken_factory():
    raise FileNotFoundError("weights/seg.pt")


def frame(i: int) -> np.ndarray:
    return np.full((24, 32, 3), i % 250, np.uint8)


async def collect(worker: PerceptionWorker, count: int, timeout_s: float = 20.0):
    return [await asyncio.wait_for(worker.get(), timeout_s) for _ in range(count)]


def test_results_come_from_a_lower_priority_child_and_keep_the_capture_stamp():
    async def main():
        async with PerceptionWorker(functools.partial(slow_echo, 0.0)) as w:
            w.submit(frame(7), 12.5, 7)
            return (await collect(w, 1))[0]

    r = asyncio.run(main())
    assert r.error is None and r.frame_index == 7 and r.stamp_s == 12.5
    assert r.detections.stamp_s == 12.5  # the capture stamp, not the time of inference
    assert r.detections.timings_ms["grey"] == 7.0  # the frame crossed the process boundary intact
    assert int(r.detections.timings_ms["pid"]) != os.getpid()
    assert r.detections.timings_ms["nice"] >= os.nice(0) + 1  # the worker yields the CPU to the control loop


def test_real_time_the_newest_frame_wins_and_drops_are_counted():
    async def main():
        async with PerceptionWorker(functools.partial(slow_echo, 0.3), realtime=True) as w:
            w.submit(frame(0), 0.0, 0)
            await asyncio.sleep(0.1)  # the child is busy with frame 0
            for i in range(1, 10):
                w.submit(frame(i), i / 30, i)
            results = await collect(w, 2)
            return results, w.frames_dropped

    results, dropped = asyncio.run(main())
    assert [r.frame_index for r in results] == [0, 9]  # frames 1..8 were stale before the child was free
    assert dropped == 8


def test_lockstep_every_frame_in_order():
    async def main():
        async with PerceptionWorker(functools.partial(slow_echo, 0.01), realtime=False) as w:
            for i in range(12):
                w.submit(frame(i), i / 30, i)
            return await collect(w, 12), w.frames_dropped

    results, dropped = asyncio.run(main())
    assert [r.frame_index for r in results] == list(range(12)) and dropped == 0


def test_a_frame_that_fails_is_reported_and_the_worker_goes_on():
    async def main():
        async with PerceptionWorker(functools.partial(slow_echo, 0.0, fail_on=1), realtime=False) as w:
            for i in range(3):
                w.submit(frame(i), float(i), i)
            return await collect(w, 3), w.frames_failed

    results, failed = asyncio.run(main())
    assert [r.detections is None for r in results] == [False, True, False]
    assert "cannot see frame 1" in results[1].error and failed == 1


def test_a_perception_that_cannot_be_built_is_a_clear_error():
    async def main():
        await PerceptionWorker(broken_factory).start()

    with pytest.raises(PerceptionUnavailable, match="FileNotFoundError: weights/seg.pt"):
        asyncio.run(main())


def test_cnn_without_weights_names_the_missing_file_and_how_to_train_it(tmp_path):
    cfg = tmp_path / "perception.yaml"
    cfg.write_text(f"weights_dir: {tmp_path / 'nowhere'}\n")
    missing = str(tmp_path / "nowhere" / "keypoints" / "best.pt")
    with pytest.raises(PerceptionUnavailable, match="mavinspect train keypoints") as early:
        check_cnn_weights(str(cfg))
    assert missing in str(early.value)

    async def main():
        await PerceptionWorker(functools.partial(cnn_perception, None, str(cfg))).start()

    with pytest.raises(PerceptionUnavailable, match="no trained weights") as late:
        asyncio.run(main())
    assert missing in str(late.value)


def test_inference_does_not_block_the_event_loop():
    """A 10 ms timer keeps ticking while the child spends 0.5 s on each of two frames."""
    async def main():
        async with PerceptionWorker(functools.partial(slow_echo, 0.5)) as w:
            w.submit(frame(0), 0.0, 0)
            ticks = []
            waiting = asyncio.ensure_future(collect(w, 1))
            while not waiting.done():
                ticks.append(time.monotonic())
                await asyncio.sleep(0.01)
            w.submit(frame(1), 0.1, 1)
            await collect(w, 1)
            return np.diff(ticks)

    gaps = asyncio.run(main())
    assert len(gaps) > 20 and gaps.max() < 0.1, gaps.max()
