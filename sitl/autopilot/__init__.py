"""The autopilots the simulator flies with: our PX4-like one (commander/navigator as a pure state machine,
the targets per flight mode, the multicopter cascade), and the real autopilots' SITL builds (PX4 SIH,
ArduCopter): where they are, starting and stopping them."""
