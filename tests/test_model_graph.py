"""Tests for the keypoint graph, its normalisation and the GCN encoders."""

import math

import pytest
import torch

from lerobot_graph_transporter.model.graph import (
    GCN,
    GraphEncoder,
    knn_adjacency,
    normalized_adjacency,
)

pytestmark = pytest.mark.usefixtures("one_thread")


def test_knn_line():
    n = 6
    pts = torch.stack([torch.linspace(-0.9, 0.9, n), torch.zeros(n)], dim=-1)[None]
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(0))
    adj = knn_adjacency(pts[:, perm], k=2)[0]
    inv = torch.argsort(perm)
    adj = adj[inv][:, inv]  # back to line order
    assert torch.equal(adj, adj.T)
    assert torch.all(adj.diagonal() == 1)
    for i in range(1, n - 1):
        assert adj[i, i - 1] == 1 and adj[i, i + 1] == 1
    # ends pick their neighbour and the one after it; symmetrising adds the reverse edge
    assert adj[0, 1] == 1 and adj[0, 2] == 1 and adj[2, 0] == 1
    assert adj[0, 3] == 0 and adj[0, n - 1] == 0
    assert set(adj.unique().tolist()) <= {0.0, 1.0}


def test_knn_ring_is_cycle():
    n = 12
    ang = torch.arange(n) * 2 * math.pi / n
    pts = torch.stack([0.5 * ang.cos(), 0.5 * ang.sin()], dim=-1)[None]
    adj = knn_adjacency(pts, k=2)[0]
    expected = torch.eye(n)
    for i in range(n):
        expected[i, (i + 1) % n] = expected[i, (i - 1) % n] = 1
    assert torch.equal(adj, expected)


def test_knn_batched_and_small():
    pts = torch.rand(3, 2, 2)
    adj = knn_adjacency(pts, k=2)  # k larger than the other vertices available
    assert torch.equal(adj, torch.ones(3, 2, 2))


def test_normalized_adjacency_regular_graph():
    n = 8
    ang = torch.arange(n) * 2 * math.pi / n
    pts = torch.stack([ang.cos(), ang.sin()], dim=-1)[None]
    a_hat = normalized_adjacency(knn_adjacency(pts, k=2))[0]
    # degree 3 everywhere (two neighbours + self): every nonzero entry is 1/3, rows sum to 1
    assert torch.allclose(a_hat.sum(-1), torch.ones(n))
    assert torch.allclose(a_hat[a_hat > 0], torch.full((3 * n,), 1 / 3))


def test_normalized_adjacency_formula():
    a = torch.tensor([[[1.0, 1, 0], [1, 1, 1], [0, 1, 1]]])
    d = a.sum(-1)[0]
    expected = a[0] / torch.sqrt(d[:, None] * d[None, :])
    assert torch.allclose(normalized_adjacency(a)[0], expected)


def test_gcn_shape_and_range():
    gcn = GCN(2, 64)
    h = gcn(torch.rand(4, 16, 2) * 2 - 1)
    assert h.shape == (4, 16, 64)
    assert (h > 0).all() and (h < 1).all()  # sigmoid


def test_gcn_layer_is_the_papers_normalised_neighbour_sum():
    """Three vertices on a line at x = 0, 1, 3, each joined to its nearest other: the path
    0-1-2 with self loops, degrees 2, 3, 2. One layer reading x alone gives
    sigmoid(sum_j x_j / sqrt(d_i d_j)) over i's neighbours j, worked out by hand."""
    gcn = GCN(2, hidden=1, num_layers=1, k_neighbors=1)
    with torch.no_grad():
        gcn.layers[0].weight.copy_(torch.tensor([[1.0, 0.0]]))
        gcn.layers[0].bias.zero_()
    points = torch.tensor([[[0.0, 0.5], [1.0, 0.5], [3.0, 0.5]]])
    r6 = math.sqrt(6)
    by_hand = torch.tensor([0 / 2 + 1 / r6, 0 / r6 + 1 / 3 + 3 / r6, 1 / r6 + 3 / 2])
    assert torch.allclose(gcn(points)[0, :, 0], torch.sigmoid(by_hand))
    # another graph, another encoding: vertex 0 joined to 2 as well
    ring = torch.ones(1, 3, 3)
    assert torch.allclose(gcn(points, ring)[0, :, 0], torch.sigmoid(torch.full((3,), 4 / 3)))


def test_gcn_explicit_adjacency_matches_default():
    torch.manual_seed(0)
    gcn = GCN(2, 8)
    pts = torch.rand(2, 5, 2)
    assert torch.allclose(gcn(pts), gcn(pts, knn_adjacency(pts, 2)))


def test_graph_encoder_shape_and_grad():
    torch.manual_seed(0)
    enc = GraphEncoder(num_keypoints=16, hidden=64, kernel_channels=3, crop_size=20)
    pts = torch.rand(2, 16, 2) * 2 - 1
    out = enc(pts)
    assert out.shape == (2, 3, 20, 20)
    assert torch.count_nonzero(out) == 0  # zero-initialised dense layer
    out.sum().backward()
    assert enc.dense.weight.grad.abs().sum() > 0


def test_graph_encoder_extra_vertex_features():
    enc = GraphEncoder(num_keypoints=4, hidden=8, kernel_channels=2, crop_size=6, vertex_features=4)
    points = torch.rand(3, 4, 4)
    assert enc(points).shape == (3, 2, 6, 6)
    with pytest.raises(ValueError, match="vertices"):
        enc(points[..., :2])
    with pytest.raises(ValueError, match="vertex_features"):
        GraphEncoder(num_keypoints=4, vertex_features=1)
