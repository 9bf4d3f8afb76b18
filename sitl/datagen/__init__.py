"""``mavinspect dataset synth``: the synthetic training set with exact labels (docs/dataset-format.md):
its cars, camera viewpoints, part-focused close-ups, image sequences for multiview fusion, rendering of the
labelled samples, and its files."""
