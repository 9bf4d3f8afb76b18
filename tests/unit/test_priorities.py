"""The real-time runner outranks the processes beside it: the simulator child and the perception
worker run at a lower CPU priority (os.nice), the worker lowest (app/cli/mission_cmd.py SIM_CHILD_NICE)."""

from __future__ import annotations

from pathlib import Path

from app.cli.cli import build_parser
from app.cli.mission_cmd import SIM_CHILD_NICE, SimChild, SimPorts
from app.drivers.perception_worker import WORKER_NICE


def test_the_simulator_child_is_started_below_the_runner_and_above_the_perception_worker(tmp_path: Path):
    child = SimChild("suv_a", (-8.0, 0.0, 0.0), 6, tmp_path / "sim.yaml", SimPorts(1, 2, 3, 4),
                     tmp_path / "events.jsonl", tmp_path / "sim.log", truth=True)
    i = child.cmd.index("--nice")
    assert int(child.cmd[i + 1]) == SIM_CHILD_NICE and 0 < SIM_CHILD_NICE < WORKER_NICE
    args = build_parser().parse_args(child.cmd[child.cmd.index("app.cli") + 1:])
    assert args.nice == SIM_CHILD_NICE
    assert build_parser().parse_args(["sim", "serve"]).nice == 0  # by hand, it runs as it is started
