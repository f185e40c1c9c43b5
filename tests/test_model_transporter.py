"""Tests for crop/correlation and the Graph-Transporter head."""

import math

import pytest
import torch

from lerobot_graph_transporter.model.keypoints import gaussian_mask, pixels_to_keypoints
from lerobot_graph_transporter.model.transporter import (
    GraphTransporterNet,
    argmax_rc,
    crop_around,
    cross_correlate,
    pixel_cross_entropy,
)

pytestmark = pytest.mark.usefixtures("one_thread")


def _direct_crop(feature, r, c, size):
    _, ch, h, w = feature.shape
    out = torch.zeros(ch, size, size)
    for i in range(size):
        for j in range(size):
            rr, cc = r - size // 2 + i, c - size // 2 + j
            if 0 <= rr < h and 0 <= cc < w:
                out[:, i, j] = feature[0, :, rr, cc]
    return out


@pytest.mark.parametrize("size", [3, 4, 5, 8])
def test_crop_matches_direct(size):
    torch.manual_seed(0)
    feat = torch.randn(2, 3, 7, 9)
    centers = torch.tensor([[0, 0], [6, 8]])
    crops = crop_around(feat, centers, size)
    assert crops.shape == (2, 3, size, size)
    for b in range(2):
        r, c = centers[b].tolist()
        assert torch.equal(crops[b], _direct_crop(feat[b : b + 1], r, c, size))


def test_crop_centre_and_border_padding():
    feat = torch.arange(1.0, 26.0).view(1, 1, 5, 5)
    centre = crop_around(feat, torch.tensor([[2, 2]]), 3)[0, 0]
    assert torch.equal(centre, feat[0, 0, 1:4, 1:4])
    corner = crop_around(feat, torch.tensor([[0, 0]]), 3)[0, 0]
    assert torch.equal(corner[0], torch.zeros(3))
    assert torch.equal(corner[:, 0], torch.zeros(3))
    assert torch.equal(corner[1:, 1:], feat[0, 0, :2, :2])
    assert corner[1, 1] == feat[0, 0, 0, 0]  # the centre of the crop is the requested pixel


def test_crop_is_differentiable_and_checks_range():
    feat = torch.randn(1, 2, 6, 6, requires_grad=True)
    crop_around(feat, torch.tensor([[1, 4]]), 4).sum().backward()
    assert feat.grad.sum() > 0
    with pytest.raises(ValueError):
        crop_around(feat, torch.tensor([[6, 0]]), 4)
    with pytest.raises(TypeError):
        crop_around(feat, torch.tensor([[1.0, 0.0]]), 4)


@pytest.mark.parametrize("method", ["fft", "conv"])
@pytest.mark.parametrize("k", [3, 4, 8])
def test_cross_correlate_matches_loop(k, method):
    torch.manual_seed(0)
    key = torch.randn(2, 3, 6, 7)
    kernel = torch.randn(2, 3, k, k)
    out = cross_correlate(key, kernel, method=method)
    assert out.shape == (2, 6, 7)
    for b in range(2):
        for r in range(6):
            for c in range(7):
                patch = _direct_crop(key[b : b + 1], r, c, k)
                expected = (patch * kernel[b]).sum() / (k * k)
                assert torch.allclose(out[b, r, c], expected, atol=1e-5)


@pytest.mark.parametrize("method", ["fft", "conv"])
@pytest.mark.parametrize("k", [5, 8, 16, 64])
def test_cross_correlate_peaks_at_crop_centre(k, method):
    torch.manual_seed(1)
    feat = torch.randn(3, 4, 32, 32)
    centers = torch.tensor([[5, 7], [16, 16], [30, 2]])
    out = cross_correlate(feat, crop_around(feat, centers, k), method=method)
    assert torch.equal(argmax_rc(out), centers)


def test_cross_correlate_fft_matches_conv_with_grad():
    torch.manual_seed(2)
    key = torch.randn(2, 3, 24, 20, requires_grad=True)
    kernel = torch.randn(2, 3, 12, 12, requires_grad=True)
    grads = []
    for method in ("fft", "conv"):
        out = cross_correlate(key, kernel, method=method)
        (out * torch.linspace(-1, 1, 480).view(1, 24, 20)).sum().backward()
        grads.append((out.detach(), key.grad.clone(), kernel.grad.clone()))
        key.grad = kernel.grad = None
    for a, b in zip(grads[0], grads[1], strict=True):
        assert torch.allclose(a, b, atol=1e-5)
    with pytest.raises(ValueError, match="method"):
        cross_correlate(key, kernel, method="loop")


def test_argmax_and_cross_entropy():
    logits = torch.zeros(2, 4, 5)
    logits[0, 1, 3] = 2.0
    logits[1, 3, 0] = 2.0
    target = torch.tensor([[1, 3], [3, 0]])
    assert torch.equal(argmax_rc(logits), target)
    loss = pixel_cross_entropy(logits, target)
    expected = -math.log(math.exp(2.0) / (math.exp(2.0) + 19))
    assert loss.item() == pytest.approx(expected, rel=1e-5)


def _inputs(b, size=32, k=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    cur, goal = torch.rand(b, 3, size, size, generator=g), torch.rand(b, 3, size, size, generator=g)
    kpc = torch.rand(b, k, 2, generator=g) * 1.6 - 0.8
    kpg = torch.rand(b, k, 2, generator=g) * 1.6 - 0.8
    pick = torch.randint(0, size, (b, 2), generator=g)
    return cur, goal, kpc, kpg, pick


def _small(use_graph=True, seed=0, **kw):
    torch.manual_seed(seed)
    args = dict(num_keypoints=8, crop_size=8, fcn_width=8, fcn_depth=2, gcn_hidden=16, use_graph=use_graph)
    args.update(kw)
    return GraphTransporterNet(**args)


@pytest.mark.parametrize("b", [1, 3])
@pytest.mark.parametrize("use_graph", [True, False])
def test_shapes(b, use_graph):
    net = _small(use_graph)
    cur, goal, kpc, kpg, pick = _inputs(b)
    p, q = net(cur, goal, kpc, kpg, pick)
    assert p.shape == q.shape == (b, 32, 32)
    pick_rc, place_rc, p2, q2 = net.predict(cur, goal, kpc, kpg)
    assert pick_rc.shape == place_rc.shape == (b, 2)
    assert pick_rc.dtype == torch.long
    assert torch.equal(pick_rc, argmax_rc(p2))
    assert torch.equal(place_rc, argmax_rc(q2))
    assert torch.allclose(p, p2)


def test_predict_place_uses_argmax_pick():
    net = _small()
    cur, goal, kpc, kpg, _ = _inputs(2)
    pick_rc, _, _, q = net.predict(cur, goal, kpc, kpg)
    _, q_forward = net(cur, goal, kpc, kpg, pick_rc)
    assert torch.allclose(q, q_forward)


@pytest.mark.parametrize("symmetries", ["none", "dihedral"])
def test_a_pick_weight_moves_the_pick_and_the_place_follows_it(symmetries):
    from lerobot_graph_transporter.model.symmetry import SYMMETRIES

    net = _small()
    cur, goal, kpc, kpg, _ = _inputs(2)
    views = SYMMETRIES[symmetries]
    pick_rc, _, _, _ = net.predict(cur, goal, kpc, kpg, symmetries=views)
    weight = torch.zeros(2, 32, 32)
    weight[0, 5, 7] = 2.0  # sample 0 may pick only here
    weight[0, 20, 20] = 1.0
    # sample 1: all zero weights leave its pick alone
    picked, placed, p, _ = net.predict(cur, goal, kpc, kpg, symmetries=views, pick_weight=weight)
    assert torch.equal(picked[1], pick_rc[1])
    assert picked[0].tolist() in ([5, 7], [20, 20]) and picked[0].tolist() != pick_rc[0].tolist()
    assert torch.equal(picked, argmax_rc(p))
    _, q_forward = net(cur, goal, kpc, kpg, picked)  # the place is the one for the weighted pick
    if symmetries == "none":
        assert torch.equal(placed, argmax_rc(q_forward))
    with pytest.raises(ValueError, match="pick_weight must be"):
        net.predict(cur, goal, kpc, kpg, pick_weight=-weight)
    with pytest.raises(ValueError, match="pick_weight must be"):
        net.predict(cur, goal, kpc, kpg, pick_weight=weight[:, :16])


def test_place_kernel_arithmetic():
    net = _small()
    with torch.no_grad():  # give the encoders nonzero outputs
        for enc in (net.encoder_t, net.encoder_g):
            if enc is None:  # shared_encoder: one encoder for both graphs
                continue
            enc.dense.weight.normal_(0, 0.1)
            enc.dense.bias.normal_(0, 0.1)
    cur, goal, kpc, kpg, pick = _inputs(2)
    _, query, key = net.feature_maps(cur, goal)
    kernel = net.place_kernel(query, pick, kpc, kpg)
    expected = crop_around(query, pick, 8) + net.encoder_g(kpg) - net.encoder_t(kpc)
    assert torch.allclose(kernel, expected)
    assert not torch.allclose(kernel, crop_around(query, pick, 8))
    direct = cross_correlate(key, expected) * gaussian_mask(kpg, 32, 32, 10.0)
    _, place = net(cur, goal, kpc, kpg, pick)
    assert torch.allclose(place, direct, atol=1e-6)


def _randomise_encoders(net):
    with torch.no_grad():  # nonzero graph offsets (the dense layers start at zero)
        for enc in (net.encoder_t, net.encoder_g):
            if enc is None:  # shared_encoder: one encoder for both graphs
                continue
            enc.dense.weight.normal_(0, 0.1)
            enc.dense.bias.normal_(0, 0.1)


def test_pick_relative_graph_kernel_depends_on_pick():
    net = _small(pick_relative_graph=True)
    _randomise_encoders(net)
    cur, goal, kpc, kpg, _ = _inputs(1)
    _, query, _ = net.feature_maps(cur, goal)
    zero_query = torch.zeros_like(query)  # leave only the graph offset in the kernel
    a = net.place_kernel(zero_query, torch.tensor([[4, 4]]), kpc, kpg)
    b = net.place_kernel(zero_query, torch.tensor([[25, 20]]), kpc, kpg)
    assert not torch.allclose(a, b)
    # the vertices are (x, y, x - x_pick, y - y_pick) with the pick pixel's centre in [-1, 1]
    pick_xy = pixels_to_keypoints(torch.tensor([[[25.5, 20.5]]]), 32, 32)
    expected = net.encoder_g(torch.cat([kpg, kpg - pick_xy], -1)) - net.encoder_t(
        torch.cat([kpc, kpc - pick_xy], -1)
    )
    assert torch.allclose(b, expected)


def test_paper_graph_offset_is_the_same_for_every_pick():
    net = _small()
    _randomise_encoders(net)
    cur, goal, kpc, kpg, _ = _inputs(1)
    _, query, _ = net.feature_maps(cur, goal)
    zero_query = torch.zeros_like(query)
    a = net.place_kernel(zero_query, torch.tensor([[4, 4]]), kpc, kpg)
    b = net.place_kernel(zero_query, torch.tensor([[25, 20]]), kpc, kpg)
    assert torch.allclose(a, b)


def test_shared_encoder_offset_vanishes_when_the_graphs_agree():
    net = _small(shared_encoder=True)
    assert net.encoder_g is None and not any(k.startswith("encoder_g") for k in net.state_dict())
    _randomise_encoders(net)
    cur, goal, kpc, kpg, pick = _inputs(2)
    _, query, _ = net.feature_maps(cur, goal)
    crop = crop_around(query, pick, net.crop_size)
    # One encoder E: the kernel is crop + E(goal) - E(current), so equal graphs add nothing ...
    assert torch.allclose(net.place_kernel(query, pick, kpc, kpc), crop, atol=1e-6)
    # ... and different ones add exactly that difference.
    expected = crop + net.encoder_t(kpg) - net.encoder_t(kpc)
    assert torch.allclose(net.place_kernel(query, pick, kpc, kpg), expected, atol=1e-6)
    assert not torch.allclose(expected, crop)


def test_paper_encoders_give_an_offset_even_when_the_graphs_agree():
    net = _small()
    _randomise_encoders(net)  # the two encoders' biases differ, as after training
    cur, goal, kpc, _, pick = _inputs(1)
    _, query, _ = net.feature_maps(cur, goal)
    crop = crop_around(query, pick, net.crop_size)
    assert not torch.allclose(net.place_kernel(query, pick, kpc, kpc), crop)


def test_knn_reaches_the_graph_encoders():
    net = _small(knn=3)
    assert net.encoder_t.gcn.k_neighbors == net.encoder_g.gcn.k_neighbors == 3


def test_masks_zero_far_from_keypoints():
    net = _small()
    cur, goal, _, _, pick = _inputs(1)
    # all keypoints in the top-left corner: the bottom-right quarter is masked out
    kpc = pixels_to_keypoints(torch.full((1, 8, 2), 4.5), 32, 32)
    kpg = pixels_to_keypoints(torch.full((1, 8, 2), 5.5), 32, 32)
    p, q = net(cur, goal, kpc, kpg, pick)
    assert p[0, 16:, 16:].abs().max() < 1e-6
    assert q[0, 16:, 16:].abs().max() < 1e-6
    assert p[0, :8, :8].abs().max() > 0


def test_no_graph_ignores_keypoints():
    net = _small(use_graph=False)
    assert net.encoder_t is None
    cur, goal, kpc, kpg, pick = _inputs(2)
    a = net(cur, goal, None, None, pick)
    b = net(cur, goal, kpc, kpg, pick)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    pick_map, _, _ = net.feature_maps(cur, goal)
    assert torch.equal(a[0], pick_map)


def test_graph_requires_keypoints():
    net = _small()
    cur, goal, kpc, _, pick = _inputs(1)
    with pytest.raises(ValueError, match="kp_goal"):
        net(cur, goal, kpc, None, pick)


def test_determinism():
    out = []
    for _ in range(2):
        net = _small(seed=3)
        cur, goal, kpc, kpg, pick = _inputs(2, seed=4)
        p, q = net(cur, goal, kpc, kpg, pick)
        (pixel_cross_entropy(p, pick) + pixel_cross_entropy(q, pick)).backward()
        out.append((p, q, net.pick_fcn.head.weight.grad.clone()))
    for x, y in zip(out[0], out[1], strict=True):
        assert torch.equal(x, y)


@pytest.mark.parametrize("use_graph", [True, False])
def test_overfit_four_frames(use_graph):
    torch.manual_seed(0)
    size, k, n = 64, 8, 4
    net = GraphTransporterNet(
        num_keypoints=k, crop_size=16, fcn_width=8, fcn_depth=3, gcn_hidden=16, use_graph=use_graph
    )
    g = torch.Generator().manual_seed(1)
    cur, goal = torch.rand(n, 3, size, size, generator=g), torch.rand(n, 3, size, size, generator=g)
    kpc = torch.rand(n, k, 2, generator=g) * 1.6 - 0.8
    kpg = torch.rand(n, k, 2, generator=g) * 1.6 - 0.8
    # targets on a keypoint, as the oracle's are on a bead
    pick_t = torch.floor((kpc[:, 0].flip(-1) + 1) * size / 2).long()
    place_t = torch.floor((kpg[:, 1].flip(-1) + 1) * size / 2).long()
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    for step in range(300):
        p, q = net(cur, goal, kpc, kpg, pick_t)
        loss = pixel_cross_entropy(p, pick_t) + pixel_cross_entropy(q, place_t)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 5 == 4:
            pick_rc, place_rc, _, _ = net.predict(cur, goal, kpc, kpg)
            if torch.equal(pick_rc, pick_t) and torch.equal(place_rc, place_t):
                break
    pick_rc, place_rc, _, _ = net.predict(cur, goal, kpc, kpg)
    assert torch.equal(pick_rc, pick_t)
    assert torch.equal(place_rc, place_t)


def test_without_masks_the_graph_offset_stays_and_the_masks_go():
    masked = _small()
    _randomise_encoders(masked)
    unmasked = _small(use_masks=False)
    unmasked.load_state_dict(masked.state_dict())  # same weights: only the masks differ
    cur, goal, kpc, kpg, pick = _inputs(2)
    pick_map, query, key = unmasked.feature_maps(cur, goal)
    pick_logits, place_logits = unmasked(cur, goal, kpc, kpg, pick)
    assert torch.equal(pick_logits, pick_map)
    kernel = crop_around(query, pick, 8) + unmasked.encoder_g(kpg) - unmasked.encoder_t(kpc)
    assert torch.allclose(place_logits, cross_correlate(key, kernel), atol=1e-6)
    masked_pick, masked_place = masked(cur, goal, kpc, kpg, pick)
    assert torch.allclose(masked_pick, pick_map * gaussian_mask(kpc, 32, 32, 10.0))
    assert torch.allclose(masked_place, place_logits * gaussian_mask(kpg, 32, 32, 10.0), atol=1e-6)
    assert not torch.allclose(masked_place, place_logits)


def test_without_the_offset_the_masks_stay_and_the_kernel_is_the_crop():
    with_offset = _small()
    _randomise_encoders(with_offset)
    no_offset = _small(use_offset=False)
    assert no_offset.encoder_t is None and no_offset.encoder_g is None
    # Same FCN weights: only the offset differs.
    no_offset.load_state_dict(
        {k: v for k, v in with_offset.state_dict().items() if not k.startswith("encoder_")}
    )
    cur, goal, kpc, kpg, pick = _inputs(2)
    pick_map, query, key = no_offset.feature_maps(cur, goal)
    pick_logits, place_logits = no_offset(cur, goal, kpc, kpg, pick)
    assert torch.allclose(pick_logits, pick_map * gaussian_mask(kpc, 32, 32, 10.0))
    plain = cross_correlate(key, crop_around(query, pick, 8)) * gaussian_mask(kpg, 32, 32, 10.0)
    assert torch.allclose(place_logits, plain, atol=1e-6)
    _, offset_place = with_offset(cur, goal, kpc, kpg, pick)
    assert not torch.allclose(offset_place, place_logits)
    with pytest.raises(ValueError, match="kp_goal"):
        no_offset(cur, goal, kpc, None, pick)  # the masks still need the goal keypoints


def test_predict_can_leave_each_trained_mask_out():
    net = _small()
    cur, goal, kpc, kpg, _ = _inputs(2)
    pick_map, query, key = net.feature_maps(cur, goal)
    masked_pick = pick_map * net.mask(kpc, 32, 32)
    # pick_only: M_t applied, M_g not; the place map is the plain correlation at that pick
    pick_rc, place_rc, p, q = net.predict(cur, goal, kpc, kpg, place_mask=False)
    assert torch.allclose(p, masked_pick)
    assert torch.equal(pick_rc, argmax_rc(masked_pick))
    unmasked_place = cross_correlate(key, net.place_kernel(query, pick_rc, kpc, kpg))
    assert torch.allclose(q, unmasked_place)
    assert torch.equal(place_rc, argmax_rc(unmasked_place))
    # none: the raw pick map too
    pick_rc, _, p, _ = net.predict(cur, goal, kpc, kpg, pick_mask=False, place_mask=False)
    assert torch.allclose(p, pick_map) and torch.equal(pick_rc, argmax_rc(pick_map))
    # the defaults are the paper's masks, which do change the maps
    _, _, p, q = net.predict(cur, goal, kpc, kpg)
    assert torch.allclose(p, masked_pick) and not torch.allclose(p, pick_map)
    assert not torch.allclose(q, unmasked_place)
