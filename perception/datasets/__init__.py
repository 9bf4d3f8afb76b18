"""Training data: the synthetic set's reader, its three training views, augmentation, PASCAL loaders."""

from .augment import NO_AUGMENT, AugmentConfig, mirror_name, mirror_permutation
from .synthetic import Sample, SyntheticSet, category_of, read_info, read_samples, split_by_car
from .views import CropConfig, KeypointView, Stage1View, Stage2View

__all__ = ["NO_AUGMENT", "AugmentConfig", "CropConfig", "KeypointView", "Sample", "Stage1View", "Stage2View",
           "SyntheticSet", "category_of", "mirror_name", "mirror_permutation", "read_info", "read_samples",
           "split_by_car"]
