"""Perception networks: stacked hourglass keypoints and dilated segmenters, in ``paper`` and ``lite`` sizes."""

from .checkpoint import load_checkpoint, model_from_checkpoint, save_checkpoint
from .common import preprocess
from .factory import (ARCHS, KIND_KEYPOINTS, KIND_SEGMENTATION, build_keypoint_net, build_segmenter,
                      default_input_size)
from .hourglass import decode_heatmaps, heatmap_targets

__all__ = ["ARCHS", "KIND_KEYPOINTS", "KIND_SEGMENTATION", "build_keypoint_net", "build_segmenter",
           "decode_heatmaps", "default_input_size", "heatmap_targets", "load_checkpoint", "model_from_checkpoint",
           "preprocess", "save_checkpoint"]
