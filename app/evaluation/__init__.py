"""``mavinspect eval``: the paper's evaluation (tables 6-7) in lockstep: its cars, conditions and ablations,
figures with their intervals, tables, progress line, the stage that failed for each part missed, its
``report.html``; and the benchmark of the template library (docs/evaluation.md)."""
