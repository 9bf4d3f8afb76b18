"""Camera-follow (``mavinspect sim follow``): our car scene rendered from another autopilot's reported pose,
that pose folded from its MAVLink, and how far the pose the app paired with each frame is from it."""
