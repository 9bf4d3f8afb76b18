"""Files of a ``mavinspect dataset synth`` set: the crash-safe writer, the readers, a progress bar.

The format is ``docs/dataset-format.md``. :class:`DatasetWriter` writes
``dataset.json`` first (``complete: false``), then each sample's image and label
files before its flushed JSON line, so whatever a crash leaves is a valid
prefix; :func:`read_info` and :func:`read_samples` read a set back. Split out of
``sitl.datagen.dataset`` (which re-exports these names) so that the independent views
(``sitl.datagen.dataset``) and the image sequences (``sitl.datagen.dataset_sequences``) share them.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

JPEG_QUALITY = 95


class DatasetWriter:
    """The output folder: ``dataset.json`` first (``complete: false``), then images and lines.

    Each sample's image and label files are written before its JSON line, and
    the line is flushed at once, so whatever a crash leaves is a valid prefix.
    """

    def __init__(self, out_dir: Path, info: dict):
        if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
            raise ValueError(f"--out {out_dir}: exists and is not an empty folder; choose a new one")
        (out_dir / "images").mkdir(parents=True, exist_ok=True)
        (out_dir / "labels").mkdir(exist_ok=True)
        (out_dir / "cars").mkdir(exist_ok=True)
        self.out_dir, self.info = out_dir, info
        self.written, self._cars = 0, set()
        self._write_info()
        self._lines = open(out_dir / "samples.jsonl", "w", encoding="utf-8")

    @property
    def car_count(self) -> int:
        return len(self._cars)

    def add_car(self, choice) -> None:
        """Write ``choice.spec`` (a ``sitl.cars.car.CarSpec``) to ``choice.file`` once."""
        if choice.file in self._cars:
            return
        path = self.out_dir / choice.file
        path.write_text(yaml.safe_dump(_plain(dataclasses.asdict(choice.spec)), sort_keys=False))
        self._cars.add(choice.file)

    def add_sample(self, index: int, rgb: np.ndarray, labels: np.ndarray, record: dict) -> None:
        name = f"{index:06d}"
        _imwrite(self.out_dir / "images" / f"{name}.jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        _imwrite(self.out_dir / "labels" / f"{name}.png", labels, [cv2.IMWRITE_PNG_COMPRESSION, 3])
        line = {"index": index, "image": f"images/{name}.jpg", "labels": f"labels/{name}.png", **record}
        self._lines.write(json.dumps(line, separators=(",", ":")) + "\n")
        self._lines.flush()
        self.written += 1

    def finish(self) -> None:
        self._lines.close()
        self.info["complete"] = self.written == self.info["count"]
        self._write_info()

    def close_incomplete(self) -> None:
        """After a failure: the lines so far stay valid; ``dataset.json`` says how many."""
        self._lines.close()
        self._write_info()

    def _write_info(self) -> None:
        self.info["written"] = self.written
        tmp = self.out_dir / "dataset.json.tmp"
        tmp.write_text(json.dumps(self.info, indent=1) + "\n")
        os.replace(tmp, self.out_dir / "dataset.json")


def _imwrite(path: Path, image: np.ndarray, params: list[int]) -> None:
    if not cv2.imwrite(str(path), np.ascontiguousarray(image), params):
        raise OSError(f"cannot write {path}")


def _plain(value):
    """Tuples to lists, numpy scalars to floats: YAML that ``load_car`` reads back."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def read_info(out_dir: str | Path) -> dict:
    return json.loads((Path(out_dir) / "dataset.json").read_text())


def read_samples(out_dir: str | Path) -> list[dict]:
    """The samples of a set, in order; a last line cut short by a crash is ignored."""
    text = (Path(out_dir) / "samples.jsonl").read_text()
    lines = text.split("\n")
    return [json.loads(line) for line in lines[:-1] if line]  # the part after the last newline is unfinished


# --- progress ------------------------------------------------------------------------------


class Progress:
    """A small progress bar on stderr: redrawn in place on a terminal, every 10 % otherwise."""

    def __init__(self, total: int, enabled: bool = True, stream=None, width: int = 30):
        self.total, self.enabled, self.width = total, enabled, width
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.done, self.t0, self._last_draw, self._last_decile = 0, time.perf_counter(), 0.0, -1

    def update(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        now = time.perf_counter()
        decile = 10 * self.done // self.total
        if self.tty and (now - self._last_draw > 0.1 or self.done == self.total):
            self.stream.write("\r" + self.line(now))
            self._last_draw = now
        elif not self.tty and decile != self._last_decile:
            self.stream.write(self.line(now) + "\n")
            self._last_decile = decile
        self.stream.flush()

    def line(self, now: float) -> str:
        frac = self.done / self.total
        filled = int(self.width * frac)
        elapsed = now - self.t0
        rate = self.done / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        eta_s = f"{eta:.0f}s" if math.isfinite(eta) else "?"
        return (f"synth {100 * frac:3.0f}% |{'#' * filled}{' ' * (self.width - filled)}| "
                f"{self.done}/{self.total} {rate:.1f} img/s eta {eta_s}")

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


__all__ = ["DatasetWriter", "JPEG_QUALITY", "Progress", "read_info", "read_samples"]
