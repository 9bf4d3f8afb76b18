"""`python -m app.evaluation.profile_lockstep`: the parts of a lockstep CNN flight, timed, and put back after."""

import pytest

from app.evaluation import profile_lockstep
from perception.cnn import CnnPerception

pytestmark = pytest.mark.slow


def test_a_short_flight_is_split_into_its_parts_and_the_methods_are_restored(tmp_path, capsys):
    before = CnnPerception.process
    assert profile_lockstep.main(["--car", "sedan", "--seconds", "4", "--out", str(tmp_path / "run")]) == 0
    assert CnnPerception.process is before
    out = capsys.readouterr().out
    for part in ("perception", "rendering", "world steps", "mission ticks", "perception part_segmenter"):
        assert part in out, out
    r = profile_lockstep.profile("sedan", 0, 2.0, str(tmp_path / "run2"))
    steps_s, steps = r["parts"]["world steps"]
    assert steps == 500 and 0 < steps_s < r["wall_s"]  # 2 s at 250 Hz
    assert sum(s for s, _ in r["parts"].values()) <= r["wall_s"] * 1.5  # disjoint but for captures' renders
