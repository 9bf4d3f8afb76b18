"""The simulated world and the drone in it: one MuJoCo model holding the car scene and the quadrotor (the
rigid body, its drag in the wind, battery, odometry with drift, rangefinders), the vehicle that joins them to
the autopilot, and ``mavinspect sim bench``'s real-time factor of physics and rendering."""
