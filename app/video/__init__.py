"""Video sources: async iterators of timestamped frames (OpenCV URLs, the simulator's MJPEG stream with its
capture stamps), and the recording of a run's video with its stamps, replayed as a source."""
