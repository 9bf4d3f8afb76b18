"""The simulator in real time behind a PX4-like MAVLink face: the face, its UDP endpoint, the decoding of
commands and setpoints, the telemetry streams, and ``mavinspect sim serve``, the process that hosts it with
the video and truth servers (signals.py: the stop event its commands share)."""
