"""Unsupervised keypoints after Kulkarni et al. 2019 and the Gaussian masks built from them.

Coordinates follow the project contract: keypoints are ``(x, y)`` in ``[-1, 1]``, x along image
columns and y along rows, with pixel centres at ``(2 * i + 1) / size - 1`` (the
``grid_sample(align_corners=False)`` convention). A float pixel coordinate ``(row, col)`` whose
centres sit at integer + 0.5 therefore maps to ``y = 2 * row / H - 1``, ``x = 2 * col / W - 1``.

Gaussian convention (a choice, documented here once): a keypoint with inverse standard deviation
``inv_std`` gives ``exp(-0.5 * inv_std**2 * ||p - kp||**2)`` in normalised coordinates, so the
authors' inverse std 10 is a standard deviation of 0.1 half-images (6.4 px at 128 px).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = [
    "KeypointDetector",
    "gaussian_maps",
    "gaussian_mask",
    "keypoints_to_pixels",
    "pixel_centers",
    "pixels_to_keypoints",
    "spatial_softmax_keypoints",
]


def pixel_centers(
    size: int, device: torch.device | None = None, dtype: torch.dtype = torch.float32
) -> Tensor:
    """Normalised coordinates of the ``size`` pixel centres along one axis, in ``(-1, 1)``."""
    return (torch.arange(size, device=device, dtype=dtype) * 2 + 1) / size - 1


def pixels_to_keypoints(rc: Tensor, height: int, width: int) -> Tensor:
    """Float pixel ``(row, col)`` (centres at integer + 0.5) -> ``(x, y)`` in ``[-1, 1]``."""
    x = 2 * rc[..., 1] / width - 1
    y = 2 * rc[..., 0] / height - 1
    return torch.stack([x, y], dim=-1)


def keypoints_to_pixels(keypoints: Tensor, height: int, width: int) -> Tensor:
    """``(x, y)`` in ``[-1, 1]`` -> float pixel ``(row, col)``; exact inverse of the above."""
    row = (keypoints[..., 1] + 1) * height / 2
    col = (keypoints[..., 0] + 1) * width / 2
    return torch.stack([row, col], dim=-1)


def spatial_softmax_keypoints(heatmaps: Tensor) -> Tensor:
    """(B, K, h, w) logits -> (B, K, 2) expected ``(x, y)`` under a softmax over all pixels.

    The softmax is taken jointly over the h*w pixels; its row and column marginals then give the
    expected y and x, which keeps the coordinates differentiable (Kulkarni et al.).
    """
    b, k, h, w = heatmaps.shape
    prob = F.softmax(heatmaps.reshape(b, k, h * w), dim=-1).reshape(b, k, h, w)
    xs = pixel_centers(w, heatmaps.device, heatmaps.dtype)
    ys = pixel_centers(h, heatmaps.device, heatmaps.dtype)
    x = (prob.sum(dim=2) * xs).sum(dim=-1)  # column marginal
    y = (prob.sum(dim=3) * ys).sum(dim=-1)  # row marginal
    return torch.stack([x, y], dim=-1)


def gaussian_maps(keypoints: Tensor, height: int, width: int, inv_std: float) -> Tensor:
    """(B, K, 2) keypoints -> (B, K, H, W) unnormalised Gaussians, 1 at the keypoint."""
    ys = pixel_centers(height, keypoints.device, keypoints.dtype)
    xs = pixel_centers(width, keypoints.device, keypoints.dtype)
    dx2 = (xs.view(1, 1, 1, width) - keypoints[..., 0, None, None]) ** 2
    dy2 = (ys.view(1, 1, height, 1) - keypoints[..., 1, None, None]) ** 2
    return torch.exp(-0.5 * inv_std**2 * (dx2 + dy2))


def gaussian_mask(keypoints: Tensor, height: int, width: int, inv_std: float) -> Tensor:
    """(B, K, 2) -> (B, H, W) sum of the keypoint Gaussians clamped to [0, 1] (masks M_t, M_g)."""
    return gaussian_maps(keypoints, height, width, inv_std).sum(dim=1).clamp(max=1.0)


def _conv(cin: int, cout: int, stride: int = 1, kernel: int = 3) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel, stride=stride, padding=kernel // 2),
        nn.GroupNorm(_groups(cout), cout),
        nn.ReLU(inplace=True),
    )


def _groups(channels: int) -> int:
    for g in (8, 4, 2):
        if channels % g == 0:
            return g
    return 1


def _trunk(in_channels: int, width: int) -> nn.Sequential:
    """Stride-4 CNN with filters w/2, w/2, w, w (16-16-32-32 at width 32)."""
    half = max(width // 2, 1)
    return nn.Sequential(
        _conv(in_channels, half, kernel=7),
        _conv(half, half, stride=2),
        _conv(half, width),
        _conv(width, width, stride=2),
    )


class KeypointDetector(nn.Module):
    """Kulkarni-style keypointer: encoder f_e, keypointer f_kp, decoder f_d, feature transport.

    Trained without labels by reconstructing a target frame from a source frame of the same
    sequence: the target's features replace the source's around the keypoints of both frames,
    so the keypoints must land on whatever moved.
    """

    stride = 4

    def __init__(
        self, num_keypoints: int = 16, in_channels: int = 3, width: int = 32, inv_std: float = 10.0
    ) -> None:
        super().__init__()
        self.num_keypoints = num_keypoints
        self.in_channels = in_channels
        self.inv_std = inv_std
        self.encoder = _trunk(in_channels, width)
        self.keypointer = nn.Sequential(_trunk(in_channels, width), nn.Conv2d(width, num_keypoints, 1))
        half = max(width // 2, 1)
        self.decoder = nn.Sequential(
            _conv(width, width),
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
            _conv(width, half),
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
            _conv(half, half),
            nn.Conv2d(half, in_channels, 3, padding=1),
        )

    def _check(self, images: Tensor) -> None:
        if images.dim() != 4 or images.shape[1] != self.in_channels:
            raise ValueError(f"expected (B, {self.in_channels}, H, W) images, got {tuple(images.shape)}")
        h, w = images.shape[-2:]
        if h % self.stride or w % self.stride:
            raise ValueError(f"image size {h}x{w} must be divisible by {self.stride}")

    def keypoints(self, images: Tensor) -> Tensor:
        """(B, C, H, W) images in [0, 1] -> (B, K, 2) keypoints ``(x, y)`` in [-1, 1]."""
        self._check(images)
        return spatial_softmax_keypoints(self.keypointer(images))

    def _feature_mask(self, keypoints: Tensor, h: int, w: int) -> Tensor:
        # One merged map per frame (sum clamped to 1) rather than Kulkarni's per-keypoint
        # sequence: the same transport in one pass and independent of keypoint order.
        return gaussian_mask(keypoints, h, w, self.inv_std).unsqueeze(1)

    def forward(self, source: Tensor, target: Tensor) -> Tensor:
        """Reconstruct ``target`` from source features with target features transported in."""
        self._check(source)
        self._check(target)
        both = torch.cat([source, target], dim=0)
        feats = self.encoder(both)
        kps = spatial_softmax_keypoints(self.keypointer(both))
        h, w = feats.shape[-2:]
        masks = self._feature_mask(kps, h, w)
        f_s, f_t = feats.chunk(2, dim=0)
        h_s, h_t = masks.chunk(2, dim=0)
        transported = (1 - h_s) * (1 - h_t) * f_s + h_t * f_t
        return self.decoder(transported)

    def reconstruction_loss(self, source: Tensor, target: Tensor, valid: Tensor | None = None) -> Tensor:
        """Mean squared reconstruction error over the samples where ``valid`` is true.

        With no valid sample the result is a zero that still depends on the parameters, so a
        training loop can call ``backward`` unconditionally.
        """
        recon = self(source, target)
        per_sample = ((recon - target) ** 2).flatten(1).mean(dim=1)
        if valid is None:
            return per_sample.mean()
        weights = valid.to(per_sample.dtype).reshape(-1)
        return (per_sample * weights).sum() / weights.sum().clamp(min=1.0)
