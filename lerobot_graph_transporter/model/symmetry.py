"""The eight symmetries of a square top-down image, for test-time augmentation.

The task looks the same under any rotation or mirror image of the table (goals are drawn at
random rotations, the physics has no preferred direction or handedness), but a trained FCN is
not exactly equivariant: its maps for a turned image, turned back, differ from its maps for the
image. Averaging them over the square's eight symmetries (``test_time_augmentation``) makes the
prediction exactly equivariant; what that is worth is measured in docs/benchmarks.md section 3
(it helped one of three trained rows). Quarter turns and mirrors permute pixels exactly, so
nothing is interpolated.

A symmetry is ``(quarter_turns, mirrored)``: mirror the columns first, then ``torch.rot90``
``quarter_turns`` times over the last two axes. Points are in the keypoints' ``[-1, 1]`` frame
(x along columns, y along rows), where each symmetry is a signed swap of x and y.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .keypoints import keypoints_to_pixels, pixels_to_keypoints

__all__ = [
    "SYMMETRIES",
    "Symmetry",
    "invert_images",
    "transform_images",
    "transform_pixels",
    "transform_points",
]

Symmetry = tuple[int, bool]
SYMMETRIES: dict[str, tuple[Symmetry, ...]] = {
    "none": ((0, False),),
    "rotations": tuple((k, False) for k in range(4)),
    "dihedral": tuple((k, m) for m in (False, True) for k in range(4)),
}
"""``test_time_augmentation`` setting -> the symmetries whose maps are averaged."""


def transform_images(images: Tensor, symmetry: Symmetry) -> Tensor:
    """(..., H, W) -> the same images under ``symmetry`` (square images only)."""
    turns, mirrored = symmetry
    if images.shape[-1] != images.shape[-2]:
        raise ValueError(f"symmetries need square images, got {tuple(images.shape[-2:])}")
    if mirrored:
        images = images.flip(-1)
    return torch.rot90(images, turns, dims=(-2, -1))


def invert_images(images: Tensor, symmetry: Symmetry) -> Tensor:
    """Undo ``transform_images``: maps computed on a transformed image, back in the image's frame."""
    turns, mirrored = symmetry
    images = torch.rot90(images, -turns, dims=(-2, -1))
    return images.flip(-1) if mirrored else images


def transform_points(xy: Tensor, symmetry: Symmetry) -> Tensor:
    """(..., 2) points in ``[-1, 1]`` -> where they are in the transformed image."""
    turns, mirrored = symmetry
    x, y = xy[..., 0], xy[..., 1]
    if mirrored:
        x = -x
    for _ in range(turns % 4):  # one rot90: row r, col c -> row (n - 1 - c), col r
        x, y = y, -x
    return torch.stack([x, y], dim=-1)


def transform_pixels(rc: Tensor, size: int, symmetry: Symmetry) -> Tensor:
    """(B, 2) integer (row, col) in a ``size`` x ``size`` image -> the pixel it moves to."""
    xy = pixels_to_keypoints(rc[:, None].float() + 0.5, size, size)
    moved = keypoints_to_pixels(transform_points(xy, symmetry), size, size)[:, 0]
    return moved.floor().long().clamp_(0, size - 1)
