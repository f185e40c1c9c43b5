"""Planar augmentation: images, pixel labels and keypoints must move together."""

from __future__ import annotations

import math

import pytest
import torch

from lerobot_graph_transporter.model.augmentation import PlanarTransform, random_planar_transform
from lerobot_graph_transporter.model.keypoints import keypoints_to_pixels, pixels_to_keypoints


def _rotation(angles: list[float]) -> torch.Tensor:
    a = torch.tensor(angles)
    return torch.stack([torch.stack([a.cos(), -a.sin()], -1), torch.stack([a.sin(), a.cos()], -1)], -2)


def test_identity_changes_nothing():
    images = torch.rand(2, 3, 16, 16)
    t = PlanarTransform.identity(2)
    assert torch.allclose(t.images(images), images, atol=1e-5)
    rc = torch.tensor([[0, 15], [7, 3]])
    assert torch.equal(t.pixels(rc, 16, 16), rc)


@pytest.mark.parametrize("angle", [math.pi / 2, math.pi, -math.pi / 2])
def test_quarter_turns_match_rot90(angle):
    images = torch.rand(1, 3, 12, 12)
    t = PlanarTransform(_rotation([angle]), torch.zeros(1, 2))
    # x right, y down: a +90 degree turn of the frame takes (x, y) to (-y, x)
    k = {math.pi / 2: 1, math.pi: 2, -math.pi / 2: 3}[angle]
    expected = torch.rot90(images, k=-k, dims=(2, 3))
    assert torch.allclose(t.images(images), expected, atol=1e-4)


@pytest.mark.parametrize("angle,shift", [(0.7, (0.1, -0.2)), (-2.3, (0.0, 0.15)), (3.0, (-0.1, 0.0))])
def test_labels_follow_the_image_content(angle, shift):
    size = 64
    rc = torch.tensor([[20, 41]])
    image = torch.zeros(1, 1, size, size)
    image[0, 0, rc[0, 0] - 1 : rc[0, 0] + 2, rc[0, 1] - 1 : rc[0, 1] + 2] = 1.0  # a 3x3 blob
    t = PlanarTransform(_rotation([angle]), torch.tensor([shift]))
    moved = t.images(image)[0, 0]
    peak = torch.tensor(divmod(int(moved.argmax()), size))
    assert (peak - t.pixels(rc, size, size)[0]).abs().max() <= 1


def test_keypoints_and_labels_agree():
    t = PlanarTransform(_rotation([1.1]), torch.tensor([[0.05, -0.1]]))
    rc = torch.tensor([[10, 50]])
    xy = pixels_to_keypoints(rc[:, None].float() + 0.5, 64, 64)
    via_points = keypoints_to_pixels(t.points(xy), 64, 64)[:, 0].floor().long()
    assert torch.equal(via_points, t.pixels(rc, 64, 64))


def test_random_transforms_keep_points_inside_and_vary():
    torch.manual_seed(0)
    points = torch.rand(64, 10, 2) * 1.2 - 0.6
    t = random_planar_transform(points, max_shift=0.2, margin=0.05)
    assert (t.points(points).abs() < 0.95).all()
    assert t.rotation[:, 0, 0].std() > 0.3, "rotations should spread over the circle"
    det = torch.linalg.det(t.rotation)
    assert torch.allclose(det, torch.ones(64), atol=1e-5)


def test_points_that_cannot_move_keep_the_identity():
    corners = torch.tensor([[[-0.99, -0.99], [0.99, 0.99], [-0.99, 0.99], [0.99, -0.99]]])
    t = random_planar_transform(corners, max_shift=0.3, margin=0.0, tries=3)
    assert torch.allclose(t.rotation, torch.eye(2)[None]) and torch.equal(t.shift, torch.zeros(1, 2))
    with pytest.raises(ValueError, match="max_shift"):
        random_planar_transform(corners, max_shift=-1.0)


def test_seeded_draws_repeat():
    points = torch.zeros(4, 1, 2)
    torch.manual_seed(3)
    a = random_planar_transform(points, 0.1)
    torch.manual_seed(3)
    b = random_planar_transform(points, 0.1)
    assert torch.equal(a.rotation, b.rotation) and torch.equal(a.shift, b.shift)


def test_a_generator_gives_its_own_stream_whatever_the_global_rng_does():
    points = torch.zeros(4, 1, 2)
    torch.manual_seed(3)
    a = random_planar_transform(points, 0.1, generator=torch.Generator().manual_seed(11))
    torch.rand(5)  # the global RNG moves on; the generator's stream does not care
    b = random_planar_transform(points, 0.1, generator=torch.Generator().manual_seed(11))
    c = random_planar_transform(points, 0.1, generator=torch.Generator().manual_seed(12))
    assert torch.equal(a.rotation, b.rotation) and torch.equal(a.shift, b.shift)
    assert not torch.equal(a.rotation, c.rotation)
