"""Tests for the Kulkarni-style keypoint detector and Gaussian maps."""

import math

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


def test_gaussian_mask_adds_overlapping_keypoints_before_clamping():
    """Two keypoints 0.2 either side of a pixel centre (two standard deviations at inv_std 10):
    there each gives exp(-2), the mask their sum; 0.1 either side, the sum passes 1 and is cut."""
    centre = 1 / 64  # the centre of pixel 32 of 64 in [-1, 1]
    for half_gap, expected in ((0.2, 2 * math.exp(-2)), (0.1, 1.0)):
        kp = torch.tensor([[[centre - half_gap, centre], [centre + half_gap, centre]]])
        mask = gaussian_mask(kp, 64, 64, 10.0)
        assert mask[0, 32, 32].item() == pytest.approx(expected, rel=1e-5)


class _PeakAt(torch.nn.Module):
    """A keypointer whose one keypoint sits on a given pixel of each frame, source then target."""

    def __init__(self, pixels: list[tuple[int, int]], size: int) -> None:
        super().__init__()
        self.pixels, self.size = pixels, size

    def forward(self, images):
        logits = torch.zeros(images.shape[0], 1, self.size, self.size)
        for i, (r, c) in enumerate(self.pixels):
            logits[i, 0, r, c] = 1e4
        return logits


def test_feature_transport_swaps_in_the_targets_features_around_both_frames_keypoints():
    """Encoder and decoder made identities: the reconstruction is the source's features, zero
    around the source's keypoint, the target's around the target's (Kulkarni's transport)."""
    torch.manual_seed(0)
    det = KeypointDetector(num_keypoints=1, width=8)
    det.encoder, det.decoder = torch.nn.Identity(), torch.nn.Identity()
    det.keypointer = _PeakAt([(4, 4), (11, 12)], 16)
    source, target = torch.rand(1, 3, 16, 16), torch.rand(1, 3, 16, 16)
    out = det(source, target)
    assert torch.allclose(out[..., 11, 12], target[..., 11, 12], atol=1e-5)  # the target's keypoint
    assert out[..., 4, 4].abs().max() < 1e-5  # the source's keypoint: its features taken out
    assert torch.allclose(out[..., 0, 15], source[..., 0, 15], atol=1e-5)  # far from both
    # in between, the two masks' blend
    h_s = gaussian_mask(pixels_to_keypoints(torch.tensor([[[4.5, 4.5]]]), 16, 16), 16, 16, 10.0)
    h_t = gaussian_mask(pixels_to_keypoints(torch.tensor([[[11.5, 12.5]]]), 16, 16), 16, 16, 10.0)
    blend = (1 - h_s) * (1 - h_t) * source + h_t * target
    assert torch.allclose(out, blend, atol=1e-5)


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
