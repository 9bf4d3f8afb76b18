"""Rendering the car scene: the MuJoCo scene (ground, lights, car, clutter, the drone camera), off-screen
RGB, instance labels and depth, ``mavinspect sim snapshot``, and the ground truth of published frames served
for the oracle perception."""
