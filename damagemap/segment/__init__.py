"""segment stage: STRNet crack segmentation (model, loss, training, calibrated cuts, tiled/TTA inference, metrics).

Public API: :func:`segment_images`, :func:`segment_folder`, :func:`segment_eval`,
:func:`train_strnet` / :class:`TrainConfig`, :func:`load_model`, :data:`DEFAULT_WEIGHTS`.
torch is imported inside the functions, so importing this package is cheap.
"""

from damagemap.segment.api import segment_eval, segment_folder, segment_images
from damagemap.segment.train import TrainConfig, train_strnet
from damagemap.segment.weights import DEFAULT_WEIGHTS, load_model

__all__ = ["DEFAULT_WEIGHTS", "TrainConfig", "load_model", "segment_eval", "segment_folder", "segment_images",
           "train_strnet"]
