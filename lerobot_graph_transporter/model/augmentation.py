"""Random planar (SE(2)) augmentation of a training sample: images, labels and keypoints alike.

Ravens trains its Transporter with a random rotation and shift of each sample; with 4,055
training frames our model fits the training batches to 2-4 px while the test error stays at
7-13 px (docs/benchmarks.md section 3), so the same remedy is offered here (``se2_augmentation``).
The task is the same under any rotation of the table: goals are drawn at random rotations and
the physics has no preferred direction.

All geometry is in the keypoints' ``[-1, 1]`` frame (x along columns, y along rows), where a
square image's rotation about its centre is a plain 2x2 rotation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor

from .keypoints import keypoints_to_pixels, pixels_to_keypoints

__all__ = ["PlanarTransform", "random_planar_transform"]


@dataclass(frozen=True)
class PlanarTransform:
    """Per sample, an image point ``p`` (in ``[-1, 1]``) moves to ``rotation @ p + shift``."""

    rotation: Tensor  # (B, 2, 2)
    shift: Tensor  # (B, 2)

    @classmethod
    def identity(cls, batch: int, device: torch.device | None = None) -> PlanarTransform:
        eye = torch.eye(2, device=device).expand(batch, 2, 2).clone()
        return cls(eye, torch.zeros(batch, 2, device=device))

    def points(self, xy: Tensor) -> Tensor:
        """(B, N, 2) points -> where they are in the transformed image."""
        return xy @ self.rotation.transpose(1, 2).to(xy.dtype) + self.shift[:, None].to(xy.dtype)

    def pixels(self, rc: Tensor, height: int, width: int) -> Tensor:
        """(B, 2) integer pixel labels -> the pixel that holds their centre after the transform."""
        xy = pixels_to_keypoints(rc[:, None].float() + 0.5, height, width)
        moved = keypoints_to_pixels(self.points(xy), height, width)[:, 0].floor().long()
        moved[:, 0].clamp_(0, height - 1)
        moved[:, 1].clamp_(0, width - 1)
        return moved

    def images(self, images: Tensor) -> Tensor:
        """(B, C, H, W) -> the transformed images; what enters from outside repeats the border
        (the table), so no black corners appear."""
        # The output pixel at q samples the input at R^T (q - t).
        inverse = self.rotation.transpose(1, 2).to(images.dtype)
        offset = -(inverse @ self.shift[:, :, None].to(images.dtype))
        grid = F.affine_grid(torch.cat([inverse, offset], dim=2), list(images.shape), align_corners=False)
        return F.grid_sample(images, grid, mode="bilinear", padding_mode="border", align_corners=False)


def random_planar_transform(
    must_stay: Tensor,
    max_shift: float,
    margin: float = 0.0,
    tries: int = 8,
    generator: torch.Generator | None = None,
) -> PlanarTransform:
    """A uniformly random rotation and a shift of up to ``max_shift`` per axis, for each sample,
    such that every point of ``must_stay`` (B, N, 2) stays inside ``[-1 + margin, 1 - margin]``.

    A sample for which ``tries`` draws all fail keeps the identity. The numbers come from
    ``generator`` (a CPU one; default: torch's global RNG) and are drawn on the CPU, so the same
    generator gives the same transforms on any device.
    """
    if max_shift < 0:
        raise ValueError(f"max_shift must be >= 0, got {max_shift}")
    b, device = must_stay.shape[0], must_stay.device
    chosen = PlanarTransform.identity(b, device)
    pending = torch.ones(b, dtype=torch.bool, device=device)
    limit = 1.0 - margin
    for _ in range(tries):
        angle = ((torch.rand(b, generator=generator) * 2 - 1) * math.pi).to(device)
        cos, sin = torch.cos(angle), torch.sin(angle)
        rotation = torch.stack([torch.stack([cos, -sin], -1), torch.stack([sin, cos], -1)], -2)
        shift = ((torch.rand(b, 2, generator=generator) * 2 - 1) * max_shift).to(device)
        candidate = PlanarTransform(rotation, shift)
        inside = (candidate.points(must_stay).abs() < limit).flatten(1).all(dim=1)
        accept = pending & inside
        chosen.rotation[accept] = rotation[accept]
        chosen.shift[accept] = shift[accept]
        pending &= ~inside
        if not pending.any():
            break
    return chosen
