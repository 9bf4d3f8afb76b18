"""Read camera calibrations: OpenCV ``FileStorage`` YAML and ROS ``camera_info`` YAML.

OpenCV's calibration samples write ``camera_matrix`` / ``distortion_coefficients``
as ``!!opencv-matrix`` under a ``%YAML:1.0`` header; ROS writes plain YAML with
``camera_matrix: {rows, cols, data}``. Both give ``image_width``/``image_height``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from config import ConfigError, read_yaml


def load_calibration(path: str | Path):
    from .geometry import PinholeCamera

    path = Path(path)
    if not path.is_file():
        raise ConfigError(str(path), "", "calibration file not found")
    head = path.read_text(errors="replace")[:64]
    K, dist, w, h = _read_opencv(path) if head.startswith("%YAML") else _read_ros(path)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ConfigError(str(path), "camera_matrix", "must be a 3x3 matrix of finite numbers with positive fx, fy")
    if not np.all(np.isfinite(dist)):
        raise ConfigError(str(path), "distortion_coefficients", "must be finite numbers")
    if dist.size not in (0, 4, 5, 8, 12, 14):
        raise ConfigError(str(path), "distortion_coefficients", f"has {dist.size} values")
    if w <= 0 or h <= 0:
        raise ConfigError(str(path), "image_width", "image_width and image_height must be positive")
    return PinholeCamera(K, w, h, dist if dist.size else np.zeros(5))


def _read_opencv(path: Path):
    import cv2

    try:  # OpenCV raises cv2.error (no ValueError) on a broken file: a one-line error naming it instead
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # SystemError: the binding's wrapper of a parse error
        raise ConfigError(str(path), "", f"OpenCV cannot parse this file: {_cv_reason(exc)}") from None
    key = "camera_matrix"
    try:
        if not fs.isOpened():
            raise ConfigError(str(path), "", "OpenCV cannot parse this file")
        K = fs.getNode("camera_matrix").mat()
        if K is None:
            raise ConfigError(str(path), "camera_matrix", "missing required key")
        key = "distortion_coefficients"
        dnode = fs.getNode("distortion_coefficients")
        dist = dnode.mat() if not dnode.empty() else None
        key = "image_width"
        w, h = fs.getNode("image_width").real(), fs.getNode("image_height").real()
        if not (np.isfinite(w) and np.isfinite(h)):
            raise ConfigError(str(path), "image_width", "image_width and image_height must be finite numbers")
        w, h = int(w), int(h)
    except (cv2.error, SystemError) as exc:
        raise ConfigError(str(path), key, f"OpenCV cannot read it: {_cv_reason(exc)}") from None
    finally:
        fs.release()
    dist = np.zeros(0) if dist is None else np.asarray(dist, dtype=float).ravel()
    return np.asarray(K, dtype=float), dist, w, h


def _cv_reason(exc) -> str:
    """The reason in a cv2.error's text, on one line (it begins with OpenCV's version and source path)."""
    text = " ".join(str(exc).split())
    return text.split(" error: ", 1)[-1]


def _read_ros(path: Path):
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(str(path), "", "expected a mapping")

    def matrix(key: str, required: bool) -> np.ndarray:
        node = data.get(key)
        if node is None:
            if required:
                raise ConfigError(str(path), key, "missing required key")
            return np.zeros(0)
        try:
            values = np.asarray(node["data"] if isinstance(node, dict) else node, dtype=float)
            if isinstance(node, dict) and "rows" in node:
                values = values.reshape(int(node["rows"]), int(node["cols"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(str(path), key, f"not a matrix: {exc}") from None
        return values

    K = matrix("camera_matrix", True).reshape(3, 3)
    dist = matrix("distortion_coefficients", False).ravel()
    for key in ("image_width", "image_height"):
        if not isinstance(data.get(key), int):
            raise ConfigError(str(path), key, "missing or not an integer")
    return K, dist, data["image_width"], data["image_height"]
