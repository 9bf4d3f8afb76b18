"""The real-time runner's take-off gate: no arming before the drone can see.

The mission's first step arms and takes off. The runner runs it only once the video delivered a frame
to perceive and the perception answered one (the video frame alone when the run has no perception),
waiting at most ``RunnerConfig.takeoff_wait_s``. Without both the take-off is refused: nothing is
armed, and the run ends with the outcome ``not flown: ...``, which names what was missing and the
video's URL (a drone never leaves the ground blind; docs/faults.md, ``video_never_starts``).
"""

from __future__ import annotations

import asyncio


class TakeoffGate:
    """``first_frame.set()`` when a frame went to perception, ``first_answer.set()`` when a result came;
    ``await refusal(perceiving, video)``: None once ready, else the run's outcome ``not flown: ...``."""

    def __init__(self, wait_s: float):
        self.wait_s = wait_s
        self.first_frame = asyncio.Event()  # the video delivered a frame to perceive
        self.first_answer = asyncio.Event()  # the perception answered one

    async def refusal(self, perceiving: bool, video) -> str | None:
        """Wait for the frame (and with ``perceiving`` the result), at most ``wait_s``; ``video``'s ``url``,
        when it has one, goes into the refusal."""
        needs = [("video frame", self.first_frame)]
        if perceiving:
            needs.append(("perception result", self.first_answer))
        waited = asyncio.gather(*(e.wait() for _, e in needs))
        try:
            await asyncio.wait_for(waited, self.wait_s)
        except TimeoutError:
            missing = " and no ".join(what for what, e in needs if not e.is_set())
            source = getattr(video, "url", None)
            return (f"not flown: no {missing} within {self.wait_s:g} s"
                    + (f" (video {source})" if source is not None else "") + "; the drone was not armed")
        return None
