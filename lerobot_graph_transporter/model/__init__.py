"""Pure-PyTorch parts of Graph-Transporter: keypoints, keypoint graph, FCNs, transporter head.

The names below are imported from their modules on first use, so that importing one numpy-only
module of the package (``model.chain``) does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_NAMES = {
    "fcn": "FCN",
    "graph": "GCN GraphEncoder knn_adjacency normalized_adjacency",
    "keypoints": "KeypointDetector gaussian_maps gaussian_mask keypoints_to_pixels pixel_centers "
    "pixels_to_keypoints spatial_softmax_keypoints",
    "transporter": "GraphTransporterNet argmax_rc crop_around cross_correlate pixel_cross_entropy",
}
_HOMES = {name: module for module, names in _NAMES.items() for name in names.split()}
__all__ = sorted(_HOMES)


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_HOMES[name]}"), name)
