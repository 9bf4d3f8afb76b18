"""How a lockstep run perceives its frames: the oracle on every frame, or the CNN as its worker would.

Both answer ``offer(frame)`` (a frame has arrived: its camera latency elapsed) and
``ready(now_s)`` -> ``[(available_s, detections, frame), ...]`` (results whose
processing started by ``now_s``; the runner hands each to the mission once
``available_s`` has passed).

- :class:`EveryFrame` (the oracle): every frame, in order, each after the perception's own
  ``available_at_s`` (the oracle's latency model).
- :class:`WorkerEmulation` (the CNN): the real-time worker's policy (app/drivers/perception_worker.py)
  on simulated time. The worker takes the newest waiting frame as soon as it is free, is then
  busy for ``latency_s``, and a frame replaced while it waited is dropped. The CNN itself runs
  synchronously, so its wall-clock cost never changes the flight: a lockstep CNN run is
  deterministic and as fast as the CPU allows, where a real-time one depends on what else
  the machine runs (a starved setpoint loop loses offboard).

The default ``latency_s`` (``CNN_LATENCY_S``) is what real-time ``mavinspect sim --perception cnn``
flights on this 2-core machine achieved while the simulator rendered beside them: 2280 frames
perceived over 206 s of a van_b flight (11 Hz, i.e. ~0.09 s each; summary.json
``frames_processed`` / ``duration_s``).
"""

from __future__ import annotations

import numpy as np

CNN_LATENCY_S = 0.09


def _pixels(f, perception):
    """The frame's image, or, for a perception that reads no pixels (``reads_pixels`` False: the oracle),
    a blank of its shape that costs no render and no memory."""
    if getattr(perception, "reads_pixels", True) or getattr(f, "rendered", True):
        return f.rgb
    return np.broadcast_to(np.zeros((1, 1, 1), np.uint8), f.shape)


class EveryFrame:
    """Perceive every frame; its result is available at ``perception.available_at_s(stamp)``."""

    def __init__(self, perception, extra_latency_s: float = 0.0):
        self.perception, self.extra_latency_s = perception, float(extra_latency_s)
        self._done: list[tuple] = []
        self.frames_dropped = 0
        self.frames_processed = 0

    def offer(self, f) -> None:
        det = self.perception.process(_pixels(f, self.perception), f.stamp_s, f.index)
        self.frames_processed += 1
        self._done.append((self.perception.available_at_s(f.stamp_s) + self.extra_latency_s, det, f))

    def ready(self, now_s: float) -> list[tuple]:
        out, self._done = self._done, []
        return out

    def close(self) -> None:
        pass


class WorkerEmulation:
    """The real-time worker's newest-frame-wins policy, ``latency_s`` per frame, on simulated time."""

    def __init__(self, perception, latency_s: float = CNN_LATENCY_S):
        if not latency_s > 0:
            raise ValueError(f"perception latency_s: must be > 0, got {latency_s!r}")
        self.perception, self.latency_s = perception, float(latency_s)
        self.waiting = None
        self.free_at_s = float("-inf")
        self.frames_dropped = 0
        self.frames_processed = 0

    def offer(self, f) -> None:
        if self.waiting is not None:
            self.frames_dropped += 1
        self.waiting = f

    def ready(self, now_s: float) -> list[tuple]:
        if self.waiting is None or now_s + 1e-9 < self.free_at_s:
            return []
        f, self.waiting = self.waiting, None
        det = self.perception.process(f.rgb, f.stamp_s, f.index)
        self.frames_processed += 1
        self.free_at_s = now_s + self.latency_s
        return [(self.free_at_s, det, f)]

    def close(self) -> None:
        close = getattr(self.perception, "close", None)
        if close is not None:
            close()


def cnn_for_lockstep(fusion: bool | None = None, config_file: str | None = None, threads: int | None = None):
    """The CNN perception of a lockstep run (app.drivers.perception_worker.cnn_perception, ``threads`` torch
    threads: 1 per run when ``mavinspect eval`` flies two at once on two cores)."""
    import dataclasses

    from perception.cnn import CnnPerception
    from perception.config import load_perception_config
    from perception.models.bundle import MissingWeightsError

    from app.drivers.perception_worker import PerceptionUnavailable

    try:
        config = load_perception_config(config_file)
        if threads is not None:
            config = dataclasses.replace(config, torch_threads=int(threads))
        return CnnPerception(config, fusion=fusion)
    except (MissingWeightsError, ValueError) as exc:
        raise PerceptionUnavailable(f"--perception cnn: {exc}") from None
