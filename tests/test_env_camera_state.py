"""Camera mapping, render agreement and the environment_state layout."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from gym_deformable.camera import (
    IMAGE_SIZE,
    METERS_PER_PIXEL,
    WORKSPACE_BOUNDS,
    pixel_to_table,
    render_top_down,
    table_to_pixel,
)
from gym_deformable.env import DeformableEnv
from gym_deformable.objects import BEAD_VISUAL_RADIUS
from gym_deformable.state import (
    ENV_STATE_DIM,
    MAX_BEADS,
    pack_environment_state,
    unpack_environment_state,
)


@pytest.fixture(scope="module")
def rope_env() -> Iterator[DeformableEnv]:
    env = DeformableEnv("rope")
    yield env
    env.close()


def test_constants() -> None:
    assert IMAGE_SIZE == 128
    assert METERS_PER_PIXEL == pytest.approx(0.00375)
    assert WORKSPACE_BOUNDS[:, 1] - WORKSPACE_BOUNDS[:, 0] == pytest.approx([0.48, 0.48])
    assert ENV_STATE_DIM == 130 and MAX_BEADS == 32


def test_round_trip_and_conventions() -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(WORKSPACE_BOUNDS[:, 0], WORKSPACE_BOUNDS[:, 1], size=(3, 5, 2))
    rc = table_to_pixel(xy)
    assert rc.shape == xy.shape
    np.testing.assert_allclose(pixel_to_table(rc), xy, atol=1e-12)
    # Corners and pixel centres.
    np.testing.assert_allclose(table_to_pixel(WORKSPACE_BOUNDS[:, 0]), [0.0, 0.0])
    np.testing.assert_allclose(table_to_pixel(WORKSPACE_BOUNDS[:, 1]), [128.0, 128.0])
    centre = pixel_to_table(np.array([0.5, 0.5]))
    np.testing.assert_allclose(centre, WORKSPACE_BOUNDS[:, 0] + 0.5 * METERS_PER_PIXEL)
    # Row grows with x, col grows with y.
    d = table_to_pixel(np.array([[0.40, 0.0], [0.41, 0.0], [0.40, 0.01]]))
    assert d[1, 0] > d[0, 0] and d[1, 1] == pytest.approx(d[0, 1])
    assert d[2, 1] > d[0, 1] and d[2, 0] == pytest.approx(d[0, 0])


def _red_mask(img: np.ndarray) -> np.ndarray:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (r > 120) & (r - g > 60) & (r - b > 60)


def test_render_agrees_with_mapping(rope_env: DeformableEnv) -> None:
    env = rope_env
    env.reset(seed=0)
    # Three isolated short pieces are awkward with a chain, so place the rope as a line and
    # compare its rendered extent and centroid with the mapping.
    xs = 0.22 + np.arange(env.n_beads) * env.chain.spacing
    xy = np.stack([xs, np.full_like(xs, 0.1)], axis=1)
    env.chain.set_xy(xy)
    img, depth, seg = render_top_down(env.client, with_depth=True, with_segmentation=True)
    assert img.shape == (128, 128, 3) and img.dtype == np.uint8
    mask = _red_mask(img)
    assert mask.sum() > 50
    rows, cols = np.nonzero(mask)
    centroid = np.array([rows.mean() + 0.5, cols.mean() + 0.5])
    expected = table_to_pixel(xy).mean(axis=0)
    assert np.abs(centroid - expected).max() < 1.0
    # Extent of the first / last bead along rows, including the 7.5 mm visual radius.
    radius_px = BEAD_VISUAL_RADIUS / METERS_PER_PIXEL
    first, last = table_to_pixel(xy[0]), table_to_pixel(xy[-1])
    assert abs(rows.min() - (first[0] - radius_px)) < 1.5
    assert abs(rows.max() + 1 - (last[0] + radius_px)) < 1.5
    # Depth: the table top (z = 0) is at the camera height, beads are nearer.
    assert depth is not None and seg is not None
    assert np.median(depth[~mask]) == pytest.approx(1.0, abs=2e-3)
    assert depth[mask].min() < 0.995


def test_depth_observation_gives_heights_of_both_images(rope_env: DeformableEnv) -> None:
    """obs_type="pixels_depth_state": the same images plus heights that read the beads (the top of
    a drawn sphere, more where one lies on another) and the table (0), the goal's kept through the
    episode."""
    from gymnasium.utils.env_checker import check_env

    env = DeformableEnv("rope", obs_type="pixels_depth_state")
    try:
        check_env(env)
        obs, _ = env.reset(seed=100001)  # a start with beads lying on beads
        assert env.observation_space.contains(obs)
        plain, _ = rope_env.reset(seed=100001)
        for key in ("top", "goal"):
            assert np.array_equal(obs["pixels"][key], plain["pixels"][key])
        current, goal, _ = unpack_environment_state(obs["environment_state"])
        for heights, beads in ((obs["depth"]["top"], current), (obs["depth"]["goal"], goal)):
            rows, cols = np.floor(table_to_pixel(beads)).astype(int).T
            at_beads = heights[rows, cols]
            bead_top = env.chain.physics.bead_half_height + BEAD_VISUAL_RADIUS
            # below the sphere's top by the pixel's offset from the bead and the sphere's facets
            assert bead_top - 0.005 < np.median(at_beads) <= bead_top
            centres = np.argwhere(np.ones(heights.shape, bool)).reshape(*heights.shape, 2) + 0.5
            nearest = np.linalg.norm(centres[:, :, None] - table_to_pixel(beads)[None, None], axis=-1).min(-1)
            assert heights[nearest > 3.0].max() < 1e-4  # the table, beyond a bead's reach
            assert (heights > 0.001).sum() > len(beads)
        assert obs["depth"]["top"].max() > bead_top + 0.002  # a bead on a bead
        assert min(obs["depth"]["top"].min(), obs["depth"]["goal"].min()) >= 0.0  # never below the table
        goal_heights = obs["depth"]["goal"].copy()
        after, *_ = env.step(env.oracle_action())
        assert np.array_equal(after["depth"]["goal"], goal_heights)
        assert not np.array_equal(after["depth"]["top"], obs["depth"]["top"])
    finally:
        env.close()


def test_arm_not_visible(rope_env: DeformableEnv) -> None:
    env = rope_env
    env.reset(seed=1)
    env.step(env.oracle_action())
    _, _, seg = render_top_down(env.client, with_segmentation=True)
    ids = set(np.unique(seg & ((1 << 24) - 1)).tolist())
    assert env.robot.arm not in ids and env.robot.cup not in ids
    assert set(env.chain.ids) & ids


def test_pack_unpack_round_trip() -> None:
    rng = np.random.default_rng(1)
    for n, ring in ((24, False), (32, True)):
        cur, goal = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
        vec = pack_environment_state(cur, goal, ring)
        assert vec.dtype == np.float32 and vec.shape == (130,)
        assert vec[0] == n and vec[1] == float(ring)
        c2, g2, r2 = unpack_environment_state(vec)
        np.testing.assert_allclose(c2, cur, atol=1e-6)
        np.testing.assert_allclose(g2, goal, atol=1e-6)
        assert r2 is ring
    vec = pack_environment_state(np.ones((24, 2)), np.ones((24, 2)), False)
    assert np.all(vec[2 + 48 : 2 + 64] == 0) and np.all(vec[2 + 64 + 48 :] == 0)


def test_pack_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError):
        pack_environment_state(np.zeros((3, 2)), np.zeros((4, 2)), False)
    with pytest.raises(ValueError):
        pack_environment_state(np.zeros((33, 2)), np.zeros((33, 2)), True)
    with pytest.raises(ValueError):
        unpack_environment_state(np.zeros(129))


def test_heights_read_from_the_camera_stop_at_the_table_and_the_camera():
    """1 m above the table: a depth of 0.99 m is 1 cm up; farther than the table (the depth
    buffer's rounding) reads 0, nearer than the camera itself reads the camera's height."""
    from gym_deformable.camera import CAMERA_HEIGHT, heights_above_table

    depth = np.array([[0.99, CAMERA_HEIGHT + 0.003], [-0.2, CAMERA_HEIGHT]])
    assert np.allclose(heights_above_table(depth), [[0.01, 0.0], [CAMERA_HEIGHT, 0.0]])
    assert heights_above_table(depth).dtype == np.float32
