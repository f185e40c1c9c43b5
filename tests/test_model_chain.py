"""The chain transfer: keypoints or object pixels ordered along the object, and a pick carried
from the current to the goal configuration by arc length."""

from __future__ import annotations

import itertools
import json

import gymnasium as gym
import numpy as np
import pytest
from gym_deformable import camera, tasks
from gym_deformable.oracle import best_correspondence

from lerobot_graph_transporter.model.chain import (
    OFF_OBJECT_PENALTY,
    SATURATION_THRESHOLD,
    ChainTransfer,
    chain_action,
    chain_order,
    chain_place,
    displacement_map,
    link_lengths,
    object_mask,
    object_points,
    resample_chain,
    smooth_chain,
)

CENTRE = camera.WORKSPACE_BOUNDS.mean(axis=1)


def _same_chain(order: np.ndarray, n: int, closed: bool) -> bool:
    """Whether ``order`` visits 0..n-1 along the chain (either way; any start if closed)."""
    steps = np.diff(np.concatenate([order, order[:1]]) if closed else order) % n
    return bool(np.all(steps == 1) or np.all(steps == n - 1))


@pytest.mark.parametrize("shape", ["line", "L", "V", "N"])
def test_shuffled_rope_points_are_put_back_in_order(shape):
    points = tasks.rope_template(shape)
    perm = np.random.default_rng(0).permutation(len(points))
    assert _same_chain(perm[chain_order(points[perm], closed=False)], len(points), closed=False)


@pytest.mark.parametrize("shape", ["circle", "square"])
def test_shuffled_ring_points_are_put_back_in_order(shape):
    points = tasks.ring_template(shape)
    perm = np.random.default_rng(1).permutation(len(points))
    assert _same_chain(perm[chain_order(points[perm], closed=True)], len(points), closed=True)


def test_a_bead_of_a_line_is_carried_to_its_place_on_an_n():
    line = tasks.rope_template("line") + CENTRE
    goal = tasks.rotate(tasks.rope_template("N"), 0.7) + CENTRE + [0.05, -0.03]
    rng = np.random.default_rng(2)
    transfer = ChainTransfer(line[rng.permutation(24)], goal[rng.permutation(24)], closed=False)
    perm = best_correspondence(line, goal, is_ring=False)  # goal k <- current perm[k]
    errors = [np.linalg.norm(transfer(line[perm[k]]) - goal[k]) for k in range(24)]
    assert max(errors) < 0.3 * tasks.BEAD_SPACING
    # the nearest point of the N is far from the right one for middle beads: the test has teeth
    nearest = [np.linalg.norm(goal - line[perm[k]], axis=1).min() for k in range(24)]
    assert max(nearest) > 3 * tasks.BEAD_SPACING


def test_a_ring_bead_is_carried_under_the_best_shift_and_direction():
    ring = tasks.ring_template("circle") + CENTRE
    goal = np.roll(tasks.ring_template("square")[::-1], 7, axis=0) + CENTRE + [0.01, 0.0]
    transfer = ChainTransfer(ring, goal, closed=True)
    perm = best_correspondence(ring, goal, is_ring=True)
    errors = np.array([np.linalg.norm(transfer(ring[perm[k]]) - goal[k]) for k in range(len(goal))])
    assert errors.mean() < 0.5 * tasks.BEAD_SPACING


def test_object_points_lie_on_the_saturated_pixels_and_are_deterministic():
    image = np.full((32, 32, 3), 0.8)
    image[10:13, 4:28] = [0.85, 0.25, 0.10]  # a red bar on a grey table
    points = object_points(image, 8)
    assert points.shape == (8, 2) and len(np.unique(points, axis=0)) == 8
    assert np.all((points[:, 0] > 10) & (points[:, 0] < 13) & (points[:, 1] > 4) & (points[:, 1] < 28))
    assert np.array_equal(points, object_points(image.copy(), 8))
    assert np.ptp(points[:, 1]) > 20  # spread over the bar, not bunched
    assert len(object_points(image, 500)) == 3 * 24  # fewer pixels than asked: all of them
    assert chain_place(np.full((32, 32, 3), 0.8), image, np.array([11, 5]), False, 8) is None


def test_chain_place_from_rendered_images_finds_the_picked_beads_target():
    env = gym.make("gym_deformable/Rope-v0", disable_env_checker=True)
    start = tasks.rope_template("line") + CENTRE
    goal = tasks.rotate(tasks.rope_template("N"), 0.4) + CENTRE + [0.06, 0.04]
    obs, _ = env.reset(seed=0, options={"initial_xy": start, "goal_xy": goal})
    current = env.unwrapped.chain.xy()
    perm = best_correspondence(current, env.unwrapped.goal_xy, is_ring=False)
    errors = []
    for k in (3, 8, 12, 16, 20):
        pick_rc = np.floor(camera.table_to_pixel(current[perm[k]])).astype(int)
        place_rc = chain_place(
            obs["pixels"]["top"] / 255.0, obs["pixels"]["goal"] / 255.0, pick_rc, closed=False, count=24
        )
        errors.append(np.linalg.norm(camera.pixel_to_table(place_rc) - env.unwrapped.goal_xy[k]))
    env.close()
    assert np.median(errors) < 0.6 * tasks.BEAD_SPACING, errors


def test_the_chain_controller_solves_a_line_to_v_task_and_the_script_reports_it(tmp_path, capsys):
    from conftest import load_script
    from gym_deformable.fingerprint import simulation_fingerprint

    script = load_script("benchmark_chain_controller")

    env = gym.make("gym_deformable/Rope-v0", disable_env_checker=True)
    start = tasks.rope_template("line") + CENTRE
    goal = tasks.rotate(tasks.rope_template("V"), 1.0) + CENTRE + [0.04, 0.02]
    obs, info = env.reset(seed=0, options={"initial_xy": start, "goal_xy": goal})
    first = info["distance"]
    for _ in range(12):
        pick, place = chain_action(obs["pixels"]["top"] / 255.0, obs["pixels"]["goal"] / 255.0, False, 24)
        action = np.concatenate([camera.pixel_to_table(pick), camera.pixel_to_table(place)])
        obs, _, solved, _, info = env.step(action.astype(np.float32))
        if solved:
            break
    env.close()
    assert first > 0.05 and info["is_success"], (first, info["distance"])

    out = tmp_path / "chain.json"
    assert script.main(["--episodes", "2", "--seed", "7", "--output", str(out), "--no-progress"]) == 0
    from lerobot_graph_transporter.evaluation.compare import load_run

    payload = load_run("chain", out)  # the summary format the comparison tools read
    assert payload["seed"] == 7 and payload["chain_links"] == "straight"
    printed = capsys.readouterr().out
    for obj in ("rope", "ring"):
        run = payload[obj]
        assert run["n_tasks"] == 2 and len(run["episode_successes"]) == 2
        assert f"{obj}: {sum(run['episode_successes'])} / 2 solved" in printed
        assert all(0 <= a <= 20 for a in run["episode_actions"])
        assert run["simulation_fingerprint"] == simulation_fingerprint()
    env = gym.make("gym_deformable/RopeRing-v0", disable_env_checker=True)
    env.reset(seed=8)
    assert payload["ring"]["episode_shapes"][1] == env.unwrapped.task_plan.shape
    env.close()


@pytest.mark.parametrize("closed", [False, True])
def test_fraction_maps_give_a_bead_and_its_goal_place_the_same_phase(closed):
    """A rope laid straight for an N goal; a ring laid round for a square goal whose beads are
    numbered from another start (turned by eleven beads): each bead's phase in the current
    image's maps is the phase at its goal place in the goal image's."""
    from lerobot_graph_transporter.model.chain import fraction_maps

    n = tasks.RING_BEADS if closed else tasks.ROPE_BEADS
    if closed:
        env = gym.make("gym_deformable/RopeRing-v0", disable_env_checker=True)
        start = tasks.ring_template("circle") + CENTRE
        # turned so that the goal chain is read from 0.92 of the way round: a shift's sign shows
        goal = np.roll(tasks.rotate(tasks.ring_template("square"), 1.5), 11, axis=0) + CENTRE + [0.04, -0.03]
    else:
        env = gym.make("gym_deformable/Rope-v0", disable_env_checker=True)
        start = tasks.rope_template("line") + CENTRE
        goal = tasks.rotate(tasks.rope_template("N"), 2.0) + CENTRE + [-0.05, 0.03]
    obs, _ = env.reset(seed=0, options={"initial_xy": start, "goal_xy": goal})
    current, goal_xy = env.unwrapped.chain.xy(), env.unwrapped.goal_xy
    env.close()
    maps = fraction_maps(obs["pixels"]["top"] / 255.0, obs["pixels"]["goal"] / 255.0, closed, n)
    assert maps.shape == (4, 128, 128)
    on_object = np.abs(maps[:2]).sum(0) > 0
    assert np.allclose(np.hypot(maps[0], maps[1])[on_object], 1.0, atol=1e-5)  # unit phasors on the object
    assert np.abs(maps[:2, ~on_object]).max() == 0  # and zero off it

    def phase(rc, channel):
        r, c = np.floor(rc).astype(int)
        return np.arctan2(maps[channel + 1, r, c], maps[channel, r, c])

    def apart(a, b):
        return abs(np.angle(np.exp(1j * (a - b))))

    perm = best_correspondence(current, goal_xy, is_ring=closed)
    gaps = [
        apart(phase(camera.table_to_pixel(current[perm[k]]), 0), phase(camera.table_to_pixel(goal_xy[k]), 2))
        for k in range(n)
    ]
    bead = 2 * np.pi / n if closed else np.pi / (n - 1)  # the phase between neighbouring beads
    assert np.median(gaps) < bead and max(gaps) < 3 * bead, np.array(gaps) / bead
    if not closed:  # the ends of the rope lie at opposite phases (0 and pi): the maps tell them apart
        ends = [phase(camera.table_to_pixel(current[perm[k]]), 0) for k in (0, n - 1)]
        assert apart(ends[0], ends[1]) > 0.8 * np.pi


def test_displacement_map_is_largest_at_the_pixels_farthest_from_their_goal():
    env = gym.make("gym_deformable/Rope-v0", disable_env_checker=True)
    start = tasks.rope_template("line") + CENTRE
    goal = start.copy()
    goal[:6] = start[6] + (start[:6] - start[6]) @ np.array([[0.0, 1.0], [-1.0, 0.0]])  # end bent 90 deg
    obs, _ = env.reset(seed=0, options={"initial_xy": start, "goal_xy": goal})
    beads = env.unwrapped.chain.xy()
    current, target = obs["pixels"]["top"] / 255.0, obs["pixels"]["goal"] / 255.0
    env.close()
    weight = displacement_map(current, target, closed=False, count=24)
    assert weight.shape == current.shape[:2] and (weight > 0).sum() > 50
    peak = camera.pixel_to_table(np.argwhere(weight == weight.max())[0] + 0.5)
    assert np.linalg.norm(beads - peak, axis=1).argmin() < 3  # the bent end's tip
    bead_0 = np.linalg.norm(goal[0] - beads[0])  # 12.5 cm
    assert 0.7 * bead_0 < weight.max() * camera.METERS_PER_PIXEL < 1.3 * bead_0
    middle = np.floor(camera.table_to_pixel(beads[16])).astype(int)
    assert weight[middle[0], middle[1]] < 0.1 * weight.max()  # in place already
    assert (weight[current.max(-1) - current.min(-1) <= 60 / 255] == 0).all()  # zero off the object
    assert displacement_map(np.full((32, 32, 3), 0.8), target, closed=False, count=24) is None


def _hairpin() -> tuple[np.ndarray, np.ndarray]:
    """A rope folded back on itself: two arms 6 px apart (rows 10 and 16, 3 px wide) joined by a
    bend, its points spaced 8 px along each arm and staggered by half that between the arms, so
    that hopping from arm to arm is shorter than walking along either."""
    mask = np.zeros((40, 80), dtype=bool)
    mask[9:12, 10:52] = mask[15:18, 10:52] = mask[9:18, 49:52] = True
    arm_a = [(10.5, c) for c in np.arange(12.0, 48.0, 8.0)]
    arm_b = [(16.5, c + 4.0) for c in np.arange(12.0, 48.0, 8.0)]
    return np.array(arm_a + [(13.5, 50.5)] + arm_b[::-1]), mask


def test_on_object_links_follow_a_folded_rope_where_straight_ones_zigzag():
    from lerobot_graph_transporter.model.chain import OFF_OBJECT_PENALTY, link_lengths

    points, mask = _hairpin()
    n = len(points)
    straight = chain_order(points, closed=False)
    assert not _same_chain(straight, n, closed=False)  # the shortest chain hops between the arms
    assert _same_chain(chain_order(points, closed=False, mask=mask), n, closed=False)
    lengths, plain = link_lengths(points, mask), link_lengths(points)
    assert np.allclose(plain, np.linalg.norm(points[:, None] - points[None], axis=-1))
    assert np.isclose(lengths[0, 1], plain[0, 1])  # along an arm: on the object all the way
    hop = lengths[0, n - 1] / plain[0, n - 1]  # arm to arm: the middle of the link is table
    assert 1.0 + 0.2 * OFF_OBJECT_PENALTY < hop < 1.0 + OFF_OBJECT_PENALTY


def test_image_chains_take_the_links_setting():
    env = gym.make("gym_deformable/Rope-v0", disable_env_checker=True)
    obs, _ = env.reset(seed=3)
    env.close()
    current, goal = obs["pixels"]["top"] / 255.0, obs["pixels"]["goal"] / 255.0
    from lerobot_graph_transporter.model.chain import image_transfer

    for links in ("straight", "on_object"):
        transfer = image_transfer(current, goal, False, 24, links=links)
        assert transfer is not None and len(transfer.current) == 24
        assert chain_action(current, goal, False, 24, links=links) is not None
    with pytest.raises(ValueError, match="links must be one of"):
        image_transfer(current, goal, False, 24, links="geodesic")


def test_dilated_grows_a_mask_by_its_eight_neighbours_and_keeps_the_shape():
    from lerobot_graph_transporter.model.chain import _dilated

    mask = np.zeros((5, 6), dtype=bool)
    mask[2, 3] = mask[0, 0] = True
    grown = _dilated(mask)
    assert grown.dtype == bool and grown.shape == mask.shape
    expected = np.zeros_like(mask)
    expected[1:4, 2:5] = True  # the inner pixel's 3x3 block
    expected[0:2, 0:2] = True  # the corner's block, clipped at the border
    assert np.array_equal(grown, expected)


def test_the_chain_controller_script_acts_in_table_units_at_any_image_size():
    """``--image-size``: the chains are read at the env's own size and the actions converted with it,
    so at 256 px as at 128 every pick lands on the rope and every place on the goal's beads (with the
    128 px conversion a 256 px action would land twice as far from the table's corner)."""
    from conftest import load_script

    script = load_script("benchmark_chain_controller")
    for size in (128, 256):
        env = gym.make("gym_deformable/Rope-v0", disable_env_checker=True, image_size=size)
        sim, step, gaps = env.unwrapped, env.step, []

        def recording(action, step=step, sim=sim, gaps=gaps):
            action = np.asarray(action, dtype=np.float64)
            on_rope = np.linalg.norm(sim.chain.xy() - action[:2], axis=1).min()
            on_goal = np.linalg.norm(sim.goal_xy - action[2:], axis=1).min()
            gaps.append((on_rope, on_goal))
            return step(action)

        env.step = recording
        result = script.episode(env, seed=11, links="on_object")
        env.close()
        assert result["actions"] == len(gaps) > 0
        assert np.max(gaps) < 1.5 * tasks.BEAD_SPACING, (size, gaps)
    with pytest.raises(SystemExit):
        script.main(["--image-size", "8"])


def test_the_controller_reads_marked_beads_by_hue_and_solves_a_task_with_them(tmp_path):
    """``links="hue"`` (the script's default with ``--bead-colors hue``): each point's place along
    the object comes from its colour, both ends of the rope's hue range included (a red just below
    hue 1 is the first bead's), the goal is read under the env's best correspondence (a ring turned
    along itself is where it belongs), the rule solves a line-to-N task from the images alone, and
    one-colour images are refused with what they need."""
    import colorsys

    from conftest import load_script
    from gym_deformable.objects import ROPE_HUE_SPAN

    from lerobot_graph_transporter.model.chain import chain_action, hue_fractions

    script = load_script("benchmark_chain_controller")
    image = np.full((4, 4, 3), 0.8)
    for col, hue in enumerate((0.0, 0.4, ROPE_HUE_SPAN, 0.98)):
        image[0, col] = colorsys.hsv_to_rgb(hue, 0.9, 0.9)
    points = np.array([[0.5, 0.5], [0.5, 1.5], [0.5, 2.5], [0.5, 3.5]])
    assert np.allclose(hue_fractions(image, points, closed=False), [0.0, 0.5, 1.0, 0.0], atol=1e-6)
    assert np.allclose(hue_fractions(image, points, closed=True), [0.0, 0.4, ROPE_HUE_SPAN, 0.98])

    env = gym.make("gym_deformable/Rope-v0", disable_env_checker=True, bead_colors="hue")
    start = tasks.rope_template("line") + CENTRE
    goal = tasks.rotate(tasks.rope_template("N"), 0.5) + CENTRE + [0.03, -0.02]
    obs, info = env.reset(seed=0, options={"initial_xy": start, "goal_xy": goal})
    for _ in range(15):
        current, goal_image = obs["pixels"]["top"] / 255.0, obs["pixels"]["goal"] / 255.0
        pick, place = chain_action(current, goal_image, False, 24, links="hue")
        action = np.concatenate([camera.pixel_to_table(pick), camera.pixel_to_table(place)])
        obs, _, solved, _, info = env.step(action.astype(np.float32))
        if solved:
            break
    env.close()
    assert info["is_success"], info["distance"]

    # a ring lying on its goal turned by five beads is solved (the env's best correspondence), and the
    # reading that turns the goal with it sends no point anywhere: five beads' hue apart is ~7 cm
    env = gym.make("gym_deformable/RopeRing-v0", disable_env_checker=True, bead_colors="hue")
    circle = tasks.ring_template("circle") + CENTRE
    obs, info = env.reset(seed=0, options={"initial_xy": circle, "goal_xy": np.roll(circle, 5, axis=0)})
    env.close()
    assert info["is_success"]
    current, goal_image = obs["pixels"]["top"] / 255.0, obs["pixels"]["goal"] / 255.0
    pick, place = chain_action(current, goal_image, True, 32, links="hue")
    assert np.linalg.norm(place - pick) * camera.METERS_PER_PIXEL < tasks.BEAD_SPACING
    env = gym.make("gym_deformable/RopeRing-v0", disable_env_checker=True)  # the paper's one colour
    obs, _ = env.reset(seed=0)
    env.close()
    with pytest.raises(ValueError, match="bead-colors hue"):
        chain_action(obs["pixels"]["top"] / 255.0, obs["pixels"]["goal"] / 255.0, True, 32, links="hue")
    with pytest.raises(SystemExit):
        script.main(["--links", "hue", "--episodes", "1"])

    out = tmp_path / "hue.json"
    args = ["--episodes", "1", "--objects", "ring", "--bead-colors", "hue", "--output", str(out)]
    assert script.main([*args, "--no-progress"]) == 0
    payload = json.loads(out.read_text())
    assert payload["bead_colors"] == "hue" and payload["chain_links"] == "hue"
    assert payload["ring"]["n_tasks"] == 1


def test_resampling_spaces_points_evenly_by_arc_length_open_or_closed():
    """A 2 x 2 square: closed, 4 samples are its 4 corners (the start is not repeated at the
    end); open, the path 0-1-2-3 (length 6) sampled at 0, 2, 4 and 6 gives the corners too."""
    square = np.array([[0.0, 0.0], [0.0, 2.0], [2.0, 2.0], [2.0, 0.0]])
    assert np.allclose(resample_chain(square, closed=True, samples=4), square)
    assert np.allclose(resample_chain(square, closed=False, samples=4), square)
    assert np.allclose(resample_chain(square, closed=True, samples=8)[1::2], [[0, 1], [1, 2], [2, 1], [1, 0]])


@pytest.mark.parametrize(
    "object_id, reading",
    [("Rope-v0", "reversed"), ("RopeRing-v0", "reversed"), ("RopeRing-v0", "turned")],
)
def test_hue_reading_of_an_object_lying_on_its_goal_sends_every_point_home(object_id, reading):
    """The object lies on its goal read the other way round (or, a ring, turned by five beads
    across where the hue wraps from 1 to 0): solved for the env, so every point's colour-read
    target is where it already is, within one bead; the reversed readings take sign -1."""
    from lerobot_graph_transporter.model.chain import HueTransfer

    closed = object_id == "RopeRing-v0"
    env = gym.make(f"gym_deformable/{object_id}", disable_env_checker=True, bead_colors="hue")
    goal = (tasks.ring_template("circle") if closed else tasks.rope_template("V")) + CENTRE
    initial = goal[::-1] if reading == "reversed" else np.roll(goal, 5, axis=0)
    obs, info = env.reset(seed=0, options={"initial_xy": initial, "goal_xy": goal})
    env.close()
    assert info["is_success"]
    count = tasks.RING_BEADS if closed else tasks.ROPE_BEADS
    transfer = HueTransfer(obs["pixels"]["top"] / 255.0, obs["pixels"]["goal"] / 255.0, closed, count)
    assert transfer.sign == (-1.0 if reading == "reversed" else 1.0)
    moved = np.linalg.norm(transfer.targets(transfer.points) - transfer.points, axis=1)
    assert moved.max() * camera.METERS_PER_PIXEL < tasks.BEAD_SPACING, moved.max()


def test_the_object_mask_is_the_pixels_whose_channels_spread_past_the_threshold():
    """Saturation, not brightness, by hand: a red and a dark red bead and a yellowish pixel
    (spread 0.75, 0.25 and 0.3 > 60/255) are the object; the grey table (its own spread 11/255),
    a spread of exactly the threshold and white are not. Only (H, W, 3) images are read."""
    image = np.full((2, 3, 3), 0.8)
    image[0, 0] = [0.85, 0.25, 0.10]
    image[0, 1] = [0.30, 0.05, 0.05]
    image[0, 2] = [0.60, 0.60, 0.30]
    image[1, 0] = [0.8 + 11 / 255, 0.8, 0.8]
    image[1, 1] = [SATURATION_THRESHOLD, 0.0, 0.0]
    image[1, 2] = [1.0, 1.0, 1.0]
    assert np.array_equal(object_mask(image), [[True, True, True], [False, False, False]])
    for bad in (np.zeros((4, 4)), np.zeros((4, 4, 4))):  # grey, RGBA
        with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
            object_mask(bad)


def test_smoothing_averages_each_point_with_its_neighbours_and_an_open_chain_keeps_its_ends():
    """The 2 x 2 square by hand: each point becomes 1/2 of itself plus 1/4 of each neighbour;
    closed, the first and last points are neighbours; open, the ends stay put. The chain given is
    left as it was (``ChainTransfer`` smooths its own ordered copies)."""
    square = np.array([[0.0, 0.0], [0.0, 2.0], [2.0, 2.0], [2.0, 0.0]])
    given = square.copy()
    assert np.allclose(smooth_chain(square, closed=True), [[0.5, 0.5], [0.5, 1.5], [1.5, 1.5], [1.5, 0.5]])
    assert np.allclose(smooth_chain(square, closed=False), [[0.0, 0.0], [0.5, 1.5], [1.5, 1.5], [2.0, 0.0]])
    assert np.array_equal(square, given)


def test_link_lengths_charge_the_share_of_each_link_that_lies_over_the_table():
    """A bar of object along pixel row 3, columns 0-11, and points at pixel centres: a link along
    it costs its length; the link between columns 8.5 and 22.5 runs 10.5 of its 14 px (3/4) over
    the table, read the same from either end; a link along row 0 (all table) costs 1 +
    OFF_OBJECT_PENALTY times its length. Row 3.5 is in pixel row 3 (floor, not rounding)."""
    mask = np.zeros((5, 24), dtype=bool)
    mask[3, :12] = True
    points = np.array([[3.5, 2.5], [3.5, 8.5], [3.5, 22.5], [0.5, 2.5], [0.5, 22.5]])
    lengths = link_lengths(points, mask)
    assert lengths[0, 1] == pytest.approx(6.0)
    half_off = 14.0 * (1.0 + 0.75 * OFF_OBJECT_PENALTY)
    assert lengths[1, 2] == pytest.approx(half_off) and lengths[2, 1] == pytest.approx(half_off)
    assert lengths[3, 4] == pytest.approx(20.0 * (1.0 + OFF_OBJECT_PENALTY))


def _tour_length(points: np.ndarray, order: np.ndarray) -> float:
    return float(np.linalg.norm(points[order] - points[np.roll(order, -1)], axis=1).sum())


def test_a_ring_is_ordered_into_the_shortest_tour_counting_the_link_that_closes_it():
    """Five points where the tour 4-1-0-2-3 has the shortest stretch before its closing link
    (3 sqrt 5 + 3) but closes with a long one (2 sqrt 5): counted whole it is 0.95 longer than
    the best tour, 0-4-1-2-3 (found by trying all 12)."""
    points = np.array([[2.0, 2.0], [3.0, 4.0], [0.0, 3.0], [0.0, 0.0], [4.0, 2.0]])
    shortest = min(_tour_length(points, np.array((0, *rest))) for rest in itertools.permutations(range(1, 5)))
    assert shortest == pytest.approx(2 + np.sqrt(5) + np.sqrt(10) + 3 + 2 * np.sqrt(2))
    assert _tour_length(points, chain_order(points, closed=True)) == pytest.approx(shortest)


def test_an_open_chain_walked_from_its_middle_is_turned_to_run_end_to_end():
    """Five points on a line, the first in the middle: walked from it alone (``starts=1``, as
    ``fraction_maps`` walks from a few points only) the walk reaches one end and jumps back, and
    2-opt must be free to reverse the stretch the walk began with. More starts than points (an
    object of 5 pixels under ``fraction_maps``' 8) walk from each point once."""
    cols = np.array([2.0, 1.0, 0.0, 3.0, 4.0])
    points = np.stack([np.zeros(5), cols], axis=1)
    end_to_end = [0.0, 1.0, 2.0, 3.0, 4.0]
    for starts in (1, 8):
        assert list(cols[chain_order(points, closed=False, starts=starts)]) in (end_to_end, end_to_end[::-1])


@pytest.mark.parametrize("points", [np.zeros((4, 3)), np.zeros((1, 2)), np.zeros(4)])
def test_chain_order_refuses_anything_but_two_or_more_2d_points(points):
    """3-D points, a single point or a flat array would otherwise be ordered into a chain silently."""
    with pytest.raises(ValueError, match="points must be"):
        chain_order(points, closed=False)


def test_on_object_links_are_charged_on_each_images_mask_grown_by_a_pixel(monkeypatch):
    """A rope's shaded edge falls below the saturation threshold, so ``links="on_object"`` orders
    both images' points on their object masks grown by one pixel (a 2 x 6 bar: its 4 x 8 block);
    ``"straight"`` on no mask."""
    import lerobot_graph_transporter.model.chain as chain_module

    image = np.full((8, 10, 3), 0.8)
    image[3:5, 2:8] = [0.85, 0.25, 0.10]
    grown = np.zeros((8, 10), dtype=bool)
    grown[2:6, 1:9] = True
    masks = []
    original = chain_module.chain_order

    def recording(points, closed, starts=None, mask=None):
        masks.append(mask)
        return original(points, closed, starts, mask)

    monkeypatch.setattr(chain_module, "chain_order", recording)
    assert chain_module.image_transfer(image, image, False, 6, links="on_object") is not None
    assert len(masks) == 2 and all(np.array_equal(mask, grown) for mask in masks)
    masks.clear()
    chain_module.image_transfer(image, image, False, 6, links="straight")
    assert masks == [None, None]
