"""Pure-PyTorch parts of Graph-Transporter: keypoints, keypoint graph, FCNs, transporter head."""

from .fcn import FCN
from .graph import GCN, GraphEncoder, knn_adjacency, normalized_adjacency
from .keypoints import (
    KeypointDetector,
    gaussian_maps,
    gaussian_mask,
    keypoints_to_pixels,
    pixel_centers,
    pixels_to_keypoints,
    spatial_softmax_keypoints,
)
from .transporter import (
    GraphTransporterNet,
    argmax_rc,
    crop_around,
    cross_correlate,
    pixel_cross_entropy,
)

__all__ = [
    "FCN",
    "GCN",
    "GraphEncoder",
    "GraphTransporterNet",
    "KeypointDetector",
    "argmax_rc",
    "crop_around",
    "cross_correlate",
    "gaussian_mask",
    "gaussian_maps",
    "keypoints_to_pixels",
    "knn_adjacency",
    "normalized_adjacency",
    "pixel_centers",
    "pixel_cross_entropy",
    "pixels_to_keypoints",
    "spatial_softmax_keypoints",
]
