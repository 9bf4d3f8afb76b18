"""``mavinspect train``: the keypoint network and the two segmenters of the cascade, one process or DDP.

Modules: ``config`` (the options as a frozen dataclass), ``data`` (sets, splits,
views, class weights), ``loop`` (the training loop, checkpoints, log),
``dist`` (torchrun / DDP with gloo on the CPU), ``progress``, ``cli``.
Kept import-light: ``mavinspect --help`` must not import torch.
"""
