"""Tests for the Kulkarni-style keypoint detector and Gaussian maps."""

import pytest
import torch

from lerobot_graph_transporter.model.keypoints import (
    KeypointDetector,
    gaussian_maps,
    gaussian_mask,
    keypoints_to_pixels,
    pixel_centers,
    pixels_to_keypoints,
    spatial_softmax_keypoints,
)

pytestmark = pytest.mark.usefixtures("one_thread")


def test_pixel_centers_grid_sample_convention():
    c = pixel_centers(4)
    assert torch.allclose(c, torch.tensor([-0.75, -0.25, 0.25, 0.75]))


def test_pixel_keypoint_round_trip():
    rc = torch.tensor([[[0.5, 0.5], [10.5, 3.5], [128.0, 0.0]]])
    kp = pixels_to_keypoints(rc, 128, 128)
    assert torch.allclose(kp[0, 0], torch.tensor([2 * 0.5 / 128 - 1, 2 * 0.5 / 128 - 1]))
    assert torch.allclose(kp[0, 2], torch.tensor([-1.0, 1.0]))  # (x, y) order
    assert torch.allclose(keypoints_to_pixels(kp, 128, 128), rc, atol=1e-5)


def test_spatial_softmax_recovers_peak():
    h, w = 16, 24
    heat = torch.full((2, 3, h, w), -50.0)
    peaks = [(3, 5), (10, 20), (0, 0), (15, 23), (7, 12), (8, 1)]
    for n, (r, c) in enumerate(peaks):
        heat[n // 3, n % 3, r, c] = 50.0
    kp = spatial_softmax_keypoints(heat)
    assert kp.shape == (2, 3, 2)
    for n, (r, c) in enumerate(peaks):
        expected = torch.tensor([(2 * c + 1) / w - 1, (2 * r + 1) / h - 1])
        assert torch.allclose(kp[n // 3, n % 3], expected, atol=1e-5)


def test_spatial_softmax_uniform_is_centre():
    kp = spatial_softmax_keypoints(torch.zeros(1, 1, 8, 8))
    assert torch.allclose(kp, torch.zeros(1, 1, 2), atol=1e-6)


def test_gaussian_maps_peak_at_keypoint():
    h = w = 32
    r, c = 5, 20
    kp = torch.tensor([[[(2 * c + 1) / w - 1, (2 * r + 1) / h - 1]]])
    maps = gaussian_maps(kp, h, w, inv_std=10.0)
    assert maps.shape == (1, 1, h, w)
    flat = maps.view(-1).argmax().item()
    assert divmod(flat, w) == (r, c)
    assert maps.max().item() == pytest.approx(1.0)
    # one standard deviation (0.1 in normalised units = 1.6 px here) away: exp(-1/2)
    kp_off = kp + torch.tensor([0.1, 0.0])
    val = gaussian_maps(kp_off, h, w, 10.0)[0, 0, r, c]
    assert val.item() == pytest.approx(float(torch.exp(torch.tensor(-0.5))), rel=1e-5)


def test_gaussian_mask_sum_clamped():
    kp = torch.tensor([[[0.0, 0.0], [0.0, 0.0], [0.9, 0.9]]])
    mask = gaussian_mask(kp, 64, 64, 10.0)
    assert mask.shape == (1, 64, 64)
    assert mask.max().item() <= 1.0
    assert mask.min().item() >= 0.0
    assert mask[0, 0, 0].item() < 1e-6  # far from every keypoint


@pytest.mark.parametrize("size", [64, 128])
def test_detector_shapes(size):
    torch.manual_seed(0)
    det = KeypointDetector(num_keypoints=16, width=16)
    imgs = torch.rand(2, 3, size, size)
    kp = det.keypoints(imgs)
    assert kp.shape == (2, 16, 2)
    assert kp.abs().max().item() <= 1.0
    recon = det(imgs, imgs.flip(0))
    assert recon.shape == imgs.shape


def test_detector_rejects_bad_size():
    det = KeypointDetector(width=8)
    with pytest.raises(ValueError, match="divisible"):
        det.keypoints(torch.rand(1, 3, 30, 32))


def test_reconstruction_loss_decreases():
    torch.manual_seed(0)
    det = KeypointDetector(num_keypoints=4, width=8)
    src = torch.zeros(1, 3, 32, 32)
    tgt = torch.zeros(1, 3, 32, 32)
    src[..., 4:10, 4:10] = 1.0
    tgt[..., 20:26, 18:24] = 1.0
    opt = torch.optim.Adam(det.parameters(), lr=1e-2)
    first = det.reconstruction_loss(src, tgt).item()
    for _ in range(30):
        opt.zero_grad()
        loss = det.reconstruction_loss(src, tgt)
        loss.backward()
        opt.step()
    assert loss.item() < 0.5 * first


def test_reconstruction_loss_valid_mask():
    torch.manual_seed(0)
    det = KeypointDetector(num_keypoints=4, width=8)
    src, tgt = torch.rand(3, 3, 16, 16), torch.rand(3, 3, 16, 16)
    valid = torch.tensor([True, False, True])
    masked = det.reconstruction_loss(src, tgt, valid)
    only = det.reconstruction_loss(src[valid], tgt[valid])
    assert torch.allclose(masked, only, atol=1e-6)
    none = det.reconstruction_loss(src, tgt, torch.zeros(3, dtype=torch.bool))
    assert none.item() == 0.0
    none.backward()  # still connected to the graph
    assert any(p.grad is not None for p in det.parameters())
