"""The seam between the app and any drone: ``VehicleLink`` and its errors (links.py), its implementations
over MAVSDK (link_mavsdk.py) and on the in-process simulator (link_sim.py), the telemetry every link reports,
and what an autopilot's flight modes mean to the app (docs/design.md "Seams")."""
