"""What only a simulated flight has: the ground truth (the oracle perception's truth providers, the
real-time runner's ``TruthMonitor`` for ``mavinspect sim`` and ``mavinspect fly --truth``, the scoring of
captures), the random start poses, and the simulator's measured safety margins. The truth is joined into
the log and the scores only; it never steers a flight."""
