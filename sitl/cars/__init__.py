"""Procedural cars: the typed shape spec, the random generator per style, the parts as geoms and the hull,
the template cars that pose induction needs (export_template.py), and the pose-induction benchmark on them."""
