"""The simulated camera as a network video stream (MJPEG over HTTP), the faults injected into it, and its
publish -> receive latency."""
