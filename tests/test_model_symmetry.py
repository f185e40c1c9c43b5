"""Test-time augmentation over the square's symmetries: images, pixels and keypoints must move
together, and the averaged prediction must be exactly equivariant."""

from __future__ import annotations

import pytest
import torch

from lerobot_graph_transporter.model.keypoints import gaussian_mask
from lerobot_graph_transporter.model.symmetry import (
    SYMMETRIES,
    invert_images,
    transform_images,
    transform_pixels,
    transform_points,
)
from lerobot_graph_transporter.model.transporter import GraphTransporterNet

ALL = SYMMETRIES["dihedral"]


def test_the_settings_are_groups_of_distinct_transforms():
    image = torch.arange(36.0).view(1, 6, 6)
    for name, group in SYMMETRIES.items():
        views = {tuple(transform_images(image, s).flatten().tolist()) for s in group}
        assert len(views) == len(group), name
        # closed: composing two members gives a member
        for a in group:
            for b in group:
                twice = tuple(transform_images(transform_images(image, a), b).flatten().tolist())
                assert twice in views, (name, a, b)


@pytest.mark.parametrize("symmetry", ALL)
def test_a_pixel_moves_with_its_image_and_comes_back(symmetry):
    size = 9
    rc = torch.tensor([[0, 0], [2, 7], [8, 3], [4, 4]])
    images = torch.zeros(len(rc), size, size)
    images[torch.arange(len(rc)), rc[:, 0], rc[:, 1]] = 1.0
    moved = transform_images(images, symmetry)
    hot = moved.flatten(1).argmax(1)
    assert torch.equal(torch.stack([hot // size, hot % size], 1), transform_pixels(rc, size, symmetry))
    assert torch.equal(invert_images(moved, symmetry), images)


@pytest.mark.parametrize("symmetry", ALL)
def test_keypoint_masks_move_with_their_image(symmetry):
    keypoints = torch.rand(2, 5, 2) * 1.6 - 0.8
    mask = gaussian_mask(keypoints, 16, 16, 10.0)
    moved = gaussian_mask(transform_points(keypoints, symmetry), 16, 16, 10.0)
    assert torch.allclose(moved, transform_images(mask, symmetry), atol=1e-5)


def test_non_square_images_are_refused():
    with pytest.raises(ValueError, match="square"):
        transform_images(torch.zeros(1, 3, 8, 16), (1, False))


@pytest.mark.parametrize("setting", ["rotations", "dihedral"])
@pytest.mark.parametrize("use_graph", [True, False])
def test_averaged_prediction_is_equivariant_and_differs_from_one_view(setting, use_graph):
    torch.manual_seed(0)
    net = GraphTransporterNet(
        num_keypoints=6, crop_size=8, fcn_width=4, fcn_depth=2, use_graph=use_graph
    ).eval()
    size = 16
    current, goal = torch.rand(2, 3, size, size), torch.rand(2, 3, size, size)
    kp_c = torch.rand(2, 6, 2) * 1.6 - 0.8 if use_graph else None
    kp_g = torch.rand(2, 6, 2) * 1.6 - 0.8 if use_graph else None
    group = SYMMETRIES[setting]
    pick_rc, place_rc, pick, place = net.predict(current, goal, kp_c, kp_g, symmetries=group)
    assert torch.allclose(pick.exp().flatten(1).sum(1), torch.ones(2), atol=1e-5)
    for s in group:
        moved = net.predict(
            transform_images(current, s),
            transform_images(goal, s),
            None if kp_c is None else transform_points(kp_c, s),
            None if kp_g is None else transform_points(kp_g, s),
            symmetries=group,
        )
        assert torch.equal(moved[0], transform_pixels(pick_rc, size, s))
        assert torch.equal(moved[1], transform_pixels(place_rc, size, s))
        assert torch.allclose(moved[2], transform_images(pick, s), atol=1e-4)
        assert torch.allclose(moved[3], transform_images(place, s), atol=1e-4)
    # one view is not equivariant: the average is not what the identity alone gives
    _, _, pick_one, _ = net.predict(current, goal, kp_c, kp_g)
    one = torch.log_softmax(pick_one.flatten(1), 1).view_as(pick_one)
    assert not torch.allclose(one, pick, atol=1e-3)
