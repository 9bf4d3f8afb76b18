"""The run folder: one folder per flight, the shared contract every tool reads.

Implements the contract of the issue-3 brief ("The run folder"):

- ``run.json`` written FIRST with ``"complete": false`` (started_utc, command line, mode,
  car, seed, perception), rewritten atomically (tmp + ``os.replace``) by :meth:`RunFolder.finish`
  with ``"complete": true``, ``finished_utc`` and ``outcome``;
- ``config.yaml``: the resolved configuration;
- ``events.jsonl`` and ``ticks.jsonl``: one JSON object per line, append-only, flushed per
  line and fsync'd on close;
- ``captures/NN_<part>.png``, ``NN_<part>_mask.png`` (0/255) and ``NN_<part>.json``;
- ``video.avi`` + ``video.frames.jsonl`` (:class:`app.video.recording.VideoRecorder`), or the null
  recorder when video is off;
- ``summary.json`` (:meth:`RunFolder.write_summary`, atomic too).

Used as a context manager, an exception escaping the block marks the run
``"aborted: <exception>"`` (complete stays true: the folder was closed properly; a folder
whose run.json says ``complete: false`` was cut short by a crash or a kill).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import enum
import json
import math
import os
import re
import sys
from pathlib import Path
from typing import Any, Mapping

import cv2
import numpy as np
import yaml

from app.video.recording import NoVideoRecorder, VideoRecorder

RUN_JSON = "run.json"
SUMMARY_JSON = "summary.json"
EVENTS_JSONL = "events.jsonl"
TICKS_JSONL = "ticks.jsonl"
CONFIG_YAML = "config.yaml"
CAPTURES_DIR = "captures"
LAST_VIEWS_DIR = "last_views"  # the last frame of each part given up (the evaluation's failure report)
VIDEO_AVI = "video.avi"
MODES = ("lockstep", "realtime")


def utc_now() -> str:
    """ISO-8601 UTC stamp with a ``Z`` suffix."""
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def default_run_dir(car: str, seed: int, root: str | Path = "runs") -> Path:
    """``runs/YYYYmmdd-HHMMSS-<car>-s<seed>/`` (UTC), made unique with a ``-N`` suffix."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{stamp}-{car}-s{seed}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def to_jsonable(value: Any) -> Any:
    """Numbers, numpy arrays, enums, dataclasses, paths -> plain JSON; NaN/inf -> null."""
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, np.ndarray):
        return [to_jsonable(v) for v in value.tolist()]
    if isinstance(value, enum.Enum):
        return to_jsonable(value.value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [to_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a tmp file, fsync, ``os.replace`` (never half a file)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_json_atomic(path: Path, data: Mapping[str, Any]) -> None:
    """``data`` as indented JSON, written by :func:`write_bytes_atomic`."""
    write_bytes_atomic(path, (json.dumps(to_jsonable(data), indent=2, allow_nan=False) + "\n").encode())


def write_png_atomic(path: Path, image: np.ndarray) -> None:
    """``image`` (BGR or grey) encoded as PNG, written by :func:`write_bytes_atomic`."""
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"cannot encode {path} as PNG (image shape {np.shape(image)})")
    write_bytes_atomic(path, buf.tobytes())


def write_text_atomic(path: Path, text: str) -> None:
    """``text`` (UTF-8), written by :func:`write_bytes_atomic`."""
    write_bytes_atomic(path, text.encode("utf-8"))


def read_run(path: str | Path) -> dict:
    """Read ``run.json`` of a run folder; adds ``"cut_short": True`` when complete is false."""
    run = json.loads((Path(path) / RUN_JSON).read_text())
    run["cut_short"] = not run.get("complete", False)
    return run


def read_jsonl(path: str | Path) -> list[dict]:
    """Every complete line of a JSONL file (a torn last line of a killed run is skipped)."""
    out = []
    for line in Path(path).read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


class _JsonLines:
    """Append-only JSON lines, flushed per line, fsync'd on close."""

    def __init__(self, path: Path):
        self.path = path
        self._fh = open(path, "a")
        self.count = 0

    def write(self, record: Mapping[str, Any]) -> None:
        self._fh.write(json.dumps(to_jsonable(record), allow_nan=False) + "\n")
        self._fh.flush()
        self.count += 1

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()


def _safe_name(part: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", str(part)).strip("._")
    if not name:
        raise ValueError(f"RunFolder.capture: part name {part!r} has no usable characters")
    return name


class RunFolder:
    """One flight's folder (see the module docstring for the contract).

    ``RunFolder(path, mode="lockstep", car="suv_a", seed=1, perception="oracle", config={...})``
    creates the folder and writes ``run.json`` (complete false) and ``config.yaml`` at once.
    """

    def __init__(self, path: str | Path, *, mode: str, car: str, seed: int, perception: str,
                 config: Mapping[str, Any] | None = None, argv: list[str] | None = None,
                 extra: Mapping[str, Any] | None = None):
        if mode not in MODES:
            raise ValueError(f"RunFolder: mode must be one of {MODES}, got {mode!r}")
        self.path = Path(path)
        if (self.path / RUN_JSON).exists():
            raise ValueError(f"RunFolder: {self.path} already holds a run ({RUN_JSON} exists)")
        self.path.mkdir(parents=True, exist_ok=True)
        (self.path / CAPTURES_DIR).mkdir(exist_ok=True)
        self.run = {"complete": False, "started_utc": utc_now(), "command_line": list(argv or sys.argv),
                    "mode": mode, "car": car, "seed": int(seed), "perception": perception,
                    **dict(extra or {})}
        write_json_atomic(self.path / RUN_JSON, self.run)
        with open(self.path / CONFIG_YAML, "w") as fh:
            yaml.safe_dump(to_jsonable(dict(config or {})), fh, sort_keys=False)
        self._events = _JsonLines(self.path / EVENTS_JSONL)
        self._ticks = _JsonLines(self.path / TICKS_JSONL)
        self.video: VideoRecorder | NoVideoRecorder = NoVideoRecorder()
        self.captures: list[dict] = []
        self.outcome: str | None = None
        self._closed = False
        self.last_t_s = 0.0  # the latest t_s written, for events raised outside the loop

    # --- streams ---------------------------------------------------------------------------
    def event(self, record: Mapping[str, Any]) -> None:
        """Append one event; it must carry ``t_s`` (float) and ``kind`` (str)."""
        if "t_s" not in record or "kind" not in record:
            raise ValueError(f"RunFolder.event: {self.path / EVENTS_JSONL}: an event needs 't_s' and "
                             f"'kind', got keys {sorted(record)}")
        self._events.write(record)
        self.last_t_s = float(record["t_s"]) if record["t_s"] is not None else self.last_t_s

    def tick(self, record: Mapping[str, Any]) -> None:
        """Append one mission tick (``t_s``, ``state``, ``part``, ``pose_ned``, ``cmd``...)."""
        if "t_s" not in record:
            raise ValueError(f"RunFolder.tick: {self.path / TICKS_JSONL}: a tick needs 't_s'")
        self._ticks.write(record)
        self.last_t_s = float(record["t_s"])

    def open_video(self, fps: float, size: tuple[int, int]) -> VideoRecorder:
        """Start ``video.avi`` (+ its stamps sidecar); ``size`` is (width_px, height_px)."""
        self.video.close()
        self.video = VideoRecorder(self.path / VIDEO_AVI, fps, size)
        return self.video

    def capture(self, part: str, rgb: np.ndarray, mask: np.ndarray | None, meta: Mapping[str, Any]) -> Path:
        """Write ``captures/NN_<part>.png`` (+ ``_mask.png`` 0/255, + ``.json``); returns the PNG path."""
        n = len(self.captures) + 1
        stem = f"{n:02d}_{_safe_name(part)}"
        cap = self.path / CAPTURES_DIR
        img_path = cap / f"{stem}.png"
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"RunFolder.capture: {img_path}: expected an HxWx3 RGB image, got {rgb.shape}")
        if not cv2.imwrite(str(img_path), cv2.cvtColor(rgb.astype(np.uint8), cv2.COLOR_RGB2BGR)):
            raise OSError(f"RunFolder.capture: cannot write {img_path}")
        record = {"part": part, **dict(meta), "image": f"{CAPTURES_DIR}/{stem}.png", "mask": None}
        if mask is not None:
            mask_path = cap / f"{stem}_mask.png"
            cv2.imwrite(str(mask_path), np.where(np.asarray(mask) > 0, 255, 0).astype(np.uint8))
            record["mask"] = f"{CAPTURES_DIR}/{stem}_mask.png"
        write_json_atomic(cap / f"{stem}.json", record)
        self.captures.append(record)
        return img_path

    def last_view(self, name: str, rgb: np.ndarray, mask: np.ndarray | None, meta: Mapping[str, Any]) -> Path:
        """Write ``last_views/<name>.png`` (+ ``_mask.png``, + ``.json``), each atomically: the last frame the
        run saw when it gave ``name`` (a part) up, for the evaluation's failure report; returns the PNG path."""
        folder = self.path / LAST_VIEWS_DIR
        folder.mkdir(exist_ok=True)
        stem = _safe_name(name)
        write_png_atomic(folder / f"{stem}.png", cv2.cvtColor(np.asarray(rgb).astype(np.uint8), cv2.COLOR_RGB2BGR))
        record = {"name": name, **dict(meta), "image": f"{LAST_VIEWS_DIR}/{stem}.png", "mask": None}
        if mask is not None:
            write_png_atomic(folder / f"{stem}_mask.png", np.where(np.asarray(mask) > 0, 255, 0).astype(np.uint8))
            record["mask"] = f"{LAST_VIEWS_DIR}/{stem}_mask.png"
        write_json_atomic(folder / f"{stem}.json", record)
        return folder / f"{stem}.png"

    def write_summary(self, summary: Mapping[str, Any]) -> Path:
        """Write ``summary.json`` atomically."""
        write_json_atomic(self.path / SUMMARY_JSON, summary)
        return self.path / SUMMARY_JSON

    # --- closing ---------------------------------------------------------------------------
    def finish(self, outcome: str, **extra: Any) -> None:
        """Close every stream (flush + fsync), then rewrite run.json with complete true."""
        if self._closed:
            return
        self._closed = True
        self.outcome = outcome
        self.video.close()
        self._events.close()
        self._ticks.close()
        self.run.update({"complete": True, "finished_utc": utc_now(), "outcome": outcome, **extra})
        write_json_atomic(self.path / RUN_JSON, self.run)

    def __enter__(self) -> "RunFolder":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc is not None:
            reason = f"{exc_type.__name__}: {exc}" if str(exc) else exc_type.__name__
            if not self._closed:
                try:
                    self.event({"t_s": self.last_t_s, "kind": "runner_exception", "error": reason})
                except Exception:  # the folder itself may be what failed
                    pass
            self.finish(f"aborted: {reason}")
        else:
            self.finish(self.outcome or "completed")
        return False
