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
