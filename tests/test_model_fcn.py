"""Tests for the small U-Net FCN."""

import pytest
import torch

from lerobot_graph_transporter.model.fcn import FCN

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.mark.parametrize(("size", "depth"), [(64, 3), (128, 3), (32, 2), (24, 3)])
def test_shape_preserved(size, depth):
    net = FCN(6, 3, width=8, depth=depth)
    out = net(torch.rand(2, 6, size, size))
    assert out.shape == (2, 3, size, size)


def test_non_square():
    net = FCN(6, 1, width=8, depth=3)
    assert net(torch.rand(1, 6, 48, 72)).shape == (1, 1, 48, 72)


def test_divisibility_error():
    net = FCN(6, 1, width=8, depth=3)
    with pytest.raises(ValueError, match="divisible by 8"):
        net(torch.rand(1, 6, 60, 64))


def test_train_eval_same_at_batch_one():
    torch.manual_seed(0)
    net = FCN(6, 1, width=8, depth=2)
    x = torch.rand(1, 6, 32, 32)
    net.train()
    a = net(x)
    net.eval()
    b = net(x)
    assert torch.allclose(a, b)


def test_parameter_budget():
    net = FCN(6, 1, width=32, depth=3)
    assert sum(p.numel() for p in net.parameters()) < 650_000


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_pixels_change_shows_at_that_pixel(seed):
    """The skip connections carry full-resolution detail: a change of one input pixel moves the
    output most within 2 px of it (through the bottleneck alone it would land anywhere in its
    8 x 8 cell's blur)."""
    torch.manual_seed(seed)
    net = FCN(6, 1, width=8, depth=3).eval()
    x = torch.rand(1, 6, 64, 64)
    poked = x.clone()
    poked[0, :, 17, 41] += 1.0
    with torch.no_grad():
        change = (net(poked) - net(x)).abs()[0, 0]
    row, col = divmod(int(change.argmax()), 64)
    assert max(abs(row - 17), abs(col - 41)) <= 2, (row, col)
