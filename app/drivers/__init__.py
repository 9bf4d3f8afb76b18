"""The one mission tick every driver runs (tick_core.py, mission_tick.py) and the drivers that run it: the
lockstep runner (simulated time), the real-time runner (wall clock, over a vehicle link), the replay of a
recorded run; with what they share: the setpoint stream and its watchdog, the pose history, the frame and
stream guards, the take-off gate, the perception worker, the fault hooks (docs/design.md "The loop")."""
