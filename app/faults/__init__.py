"""``mavinspect faults``: the fault matrix, every field fault injected in each mission phase of a lockstep
flight (or, ``--realtime``, of the whole program in real time): the cases, their injectors, the flight of
one case and its verdict (docs/faults.md)."""
