"""Graph over keypoints and its GCN encoding into a place-kernel offset (paper eq. 3).

A rope or ring bead is constrained by its two neighbours, so each keypoint is joined to its
``k = 2`` nearest others; the binary adjacency is symmetrised and given self loops, as in the
authors' code.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["GCN", "GraphEncoder", "knn_adjacency", "normalized_adjacency"]


def knn_adjacency(points: Tensor, k: int = 2) -> Tensor:
    """(B, K, 2) points -> (B, K, K) binary symmetric adjacency with self loops.

    Vertex i is joined to its ``k`` nearest other vertices (Euclidean); the relation is then
    symmetrised (A or A^T). Not differentiable (it is a selection).
    """
    b, n, _ = points.shape
    eye = torch.eye(n, dtype=torch.bool, device=points.device).expand(b, n, n)
    k = min(k, n - 1)
    adj = eye.clone()
    if k > 0:
        dist = torch.cdist(points.detach(), points.detach())
        dist = dist.masked_fill(eye, float("inf"))
        nearest = dist.topk(k, dim=-1, largest=False).indices  # (B, K, k)
        knn = torch.zeros(b, n, n, dtype=torch.bool, device=points.device)
        knn.scatter_(2, nearest, True)
        adj = adj | knn | knn.transpose(1, 2)
    return adj.to(points.dtype)


def normalized_adjacency(adjacency: Tensor) -> Tensor:
    """A -> D^{-1/2} A D^{-1/2}, i.e. 1 / c_ij with c_ij = sqrt(d_i d_j) in the paper's eq. 3."""
    deg = adjacency.sum(dim=-1)
    inv_sqrt = deg.clamp(min=1e-12).rsqrt()
    return adjacency * inv_sqrt.unsqueeze(-1) * inv_sqrt.unsqueeze(-2)


class GCN(nn.Module):
    """Graph convolution H^{l+1} = sigmoid(Â H^l W^l + b^l); sigmoid as in the authors' code."""

    def __init__(
        self, in_features: int = 2, hidden: int = 64, num_layers: int = 2, k_neighbors: int = 2
    ) -> None:
        super().__init__()
        self.k_neighbors = k_neighbors
        dims = [in_features] + [hidden] * num_layers
        pairs = zip(dims[:-1], dims[1:], strict=True)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in pairs)

    def forward(self, points: Tensor, adjacency: Tensor | None = None) -> Tensor:
        """(B, K, in_features) vertex features (the keypoint positions) -> (B, K, hidden)."""
        if adjacency is None:
            adjacency = knn_adjacency(points[..., :2], self.k_neighbors)
        a_hat = normalized_adjacency(adjacency)
        h = points
        for layer in self.layers:
            h = torch.sigmoid(a_hat @ layer(h))
        return h


class GraphEncoder(nn.Module):
    """GCN, flatten and a dense layer to a (C, crop, crop) offset for the place kernel.

    The dense layer starts at zero so that, before training moves it, K_g - K_t vanishes and the
    place kernel is the plain query crop (the no-graph Transporter); gradients still reach it.
    Vertices carry ``vertex_features`` numbers each, the first two being the keypoint position
    (the k-NN graph is built from those); the paper uses the position alone.
    """

    def __init__(
        self,
        num_keypoints: int = 16,
        hidden: int = 64,
        kernel_channels: int = 3,
        crop_size: int = 64,
        k_neighbors: int = 2,
        vertex_features: int = 2,
    ) -> None:
        super().__init__()
        if vertex_features < 2:
            raise ValueError(f"vertex_features must be >= 2 (the position first), got {vertex_features}")
        self.num_keypoints = num_keypoints
        self.vertex_features = vertex_features
        self.kernel_shape = (kernel_channels, crop_size, crop_size)
        self.gcn = GCN(vertex_features, hidden, num_layers=2, k_neighbors=k_neighbors)
        self.dense = nn.Linear(num_keypoints * hidden, kernel_channels * crop_size * crop_size)
        nn.init.zeros_(self.dense.weight)
        nn.init.zeros_(self.dense.bias)

    def forward(self, points: Tensor, adjacency: Tensor | None = None) -> Tensor:
        """(B, K, vertex_features) keypoints -> (B, C, crop, crop) kernel offset."""
        if points.dim() != 3 or points.shape[1:] != (self.num_keypoints, self.vertex_features):
            raise ValueError(
                f"expected (B, {self.num_keypoints}, {self.vertex_features}) vertices, "
                f"got {tuple(points.shape)}"
            )
        h = self.gcn(points, adjacency).flatten(1)
        return self.dense(h).view(points.shape[0], *self.kernel_shape)
