"""Why a part did not converge: the stage of the method that failed, read from its run folder.

For every part an evaluation run asked for and did not converge on, :func:`failures` names the
first stage that explains it, from the run's ``events.jsonl`` and ``ticks.jsonl``:

- ``no car found``: the stereo initialisation never had two views of the car (no induction);
- ``alignment``: the views were there, the pose induction never succeeded;
- ``side navigation``: the part's side was skipped (its side PBVS timed out);
- ``part never seen``: Part-IBVS gave the part up without ever measuring its mask;
- ``timeout``: Part-IBVS measured the mask and gave up (timeout, or perception lost for good);
- ``wrong mask``: the mission captured the part, on a mask whose measured area or centroid the true
  part does not have (a wrong or partial segmentation, or another part);
- ``not reached``: the run ended (abort, out of time) before the part's turn.

Each failure carries the picture the run saw: the capture (``captures/``) for a wrong mask, else the
last view the lockstep runner saved when the part was given up (``last_views/``).
"""

from __future__ import annotations

from pathlib import Path

from app.report.runlog import read_jsonl

STAGES = ("no car found", "alignment", "side navigation", "part never seen", "timeout", "wrong mask",
          "not reached")


def _jsonl(path: Path) -> list[dict]:
    """The complete lines of a run's log (none when the run never wrote it)."""
    return read_jsonl(path) if path.exists() else []


def _image(run_dir: Path, rel: str | None) -> str | None:
    return str(run_dir / rel) if rel and (run_dir / rel).exists() else None


def failures(run: dict) -> list[dict]:
    """``[{part, stage, detail, image, mask}]`` for each non-converged part of one run's summary
    (``run["run_dir"]`` its folder); an empty list when every part converged."""
    missed = [p for p in run.get("parts", []) if not p.get("converged")]
    if not missed:
        return []
    run_dir = Path(run.get("run_dir", ""))
    events = _jsonl(run_dir / "events.jsonl")
    kinds = [e.get("kind") for e in events]
    skipped = {e["part"]: e.get("reason") for e in events if e.get("kind") == "part_skipped"}
    induced = "induced" in kinds
    views = kinds.count("stereo_view")
    measured: set[str] = set()
    ticks = _jsonl(run_dir / "ticks.jsonl") if any(skipped.get(p["name"]) == "part" for p in missed) else []
    for t in ticks:
        if t.get("state") == "PART_IBVS" and t.get("feature_error") is not None:
            measured.add(t.get("part"))
    out = []
    for p in missed:
        name = p["name"]
        if p.get("captured"):
            stage = "wrong mask"
            detail = (f"captured on a mask the mission measured at {p.get('measured_area_pct', float('nan')):.2f} % "
                      f"(true area {p['area_pct']:.2f} %, target {p['area_target_pct']:g} %, centroid offset "
                      f"{p.get('centroid_offset') or 0:.2f})")
        elif not induced:
            stage = "no car found" if views < 2 else "alignment"
            detail = run.get("outcome", "")
        elif skipped.get(name) == "side":
            stage, detail = "side navigation", "the part's side was skipped"
        elif skipped.get(name) == "part":
            stage = "timeout" if name in measured else "part never seen"
            detail = "Part-IBVS measured the mask, then gave up" if name in measured else \
                "Part-IBVS never measured the part's mask"
        else:
            stage, detail = "not reached", run.get("outcome", "")
        view = f"captures/{Path(p['image']).name}" if p.get("captured") and p.get("image") else f"last_views/{name}.png"
        mask = view.replace(".png", "_mask.png")
        out.append({"part": name, "stage": stage, "detail": detail, "image": _image(run_dir, view),
                    "mask": _image(run_dir, mask)})
    return out
