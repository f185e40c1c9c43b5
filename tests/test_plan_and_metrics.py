"""Task plan bookkeeping and the paper's metrics (pure functions, no simulation)."""

import json
import math
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lerobot_graph_transporter.demonstrations.plan import GenerationPlan, parse_range, task_seed
from lerobot_graph_transporter.evaluation.lerobot_runs import learning_curve, summarize_eval
from lerobot_graph_transporter.evaluation.metrics import (
    imitation_error,
    mcnemar_exact_p,
    paired_error_difference,
    paired_success,
    wilson_interval,
)
from lerobot_graph_transporter.evaluation.results import (
    NOTES_FILE,
    replace_notes,
    results_json,
    results_markdown,
    write_results,
)


def test_paper_plan_has_the_papers_split():
    plan = GenerationPlan()
    assert plan.split_sizes() == {"train": 400, "val": 50, "test": 50}
    tasks = plan.tasks()
    assert len(tasks) == 1000
    for obj in ("rope", "ring"):
        counts = {s: sum(t.object == obj and t.split == s for t in tasks) for s in ("train", "val", "test")}
        assert counts == {"train": 400, "val": 50, "test": 50}
    # train first, then val, then test: each split is one contiguous block
    order = [t.split for t in tasks]
    assert order == sorted(order, key=["train", "val", "test"].index)
    assert [t.index for t in tasks] == list(range(1000))
    assert len({t.seed for t in tasks}) == 1000


def test_plan_is_a_pure_function_of_its_arguments():
    a = GenerationPlan(tasks_per_object=5, seed=3).tasks()
    b = GenerationPlan(tasks_per_object=5, seed=3).tasks()
    c = GenerationPlan(tasks_per_object=5, seed=4).tasks()
    assert a == b
    assert [t.seed for t in a] != [t.seed for t in c]
    assert task_seed(3, 0) == a[0].seed
    # neighbouring plan seeds share no task (seed + index would make plan 4 plan 3 moved by one)
    assert not {t.seed for t in a} & {t.seed for t in c}
    # objects interleaved inside each split: rope, ring, rope, ring...
    assert [t.object for t in a] == ["rope", "ring"] * 5


def test_tiny_plan_keeps_one_held_out_task_per_split():
    assert GenerationPlan(tasks_per_object=4).split_sizes() == {"train": 2, "val": 1, "test": 1}


@pytest.mark.parametrize(
    "kwargs",
    [
        {"tasks_per_object": 0},
        {"objects": ("rope", "cloth")},
        {"objects": ()},
        {"val_fraction": 0.6, "test_fraction": 0.5},
        {"objects": ("rope", "rope")},
        {"val_fraction": -0.1},
        {"max_actions": 0},
    ],
)
def test_bad_plans_are_rejected(kwargs):
    with pytest.raises(ValueError):
        GenerationPlan(**kwargs)


def test_plan_json_round_trip(tmp_path):
    plan = GenerationPlan(tasks_per_object=7, objects=("ring",), seed=9)
    plan.save(tmp_path / "plan.json")
    assert GenerationPlan.load(tmp_path / "plan.json") == plan


def test_goal_shapes_go_to_the_objects_that_have_them():
    """Each object's tasks carry its own share of --goal-shapes; a default plan's JSON is unchanged
    (so older staging folders still resume), a shaped one round-trips, and mistakes are refused."""
    plan = GenerationPlan(tasks_per_object=3, goal_shapes=("square", "N", "random"))
    shapes = {t.object: t.goal_shapes for t in plan.tasks()}
    assert shapes == {"rope": ("N", "random"), "ring": ("square", "random")}
    assert GenerationPlan.from_json(json.loads(json.dumps(plan.to_json()))) == plan
    # the same set spelled in another order (or twice) is the same plan, so a resumed run matches
    assert GenerationPlan(tasks_per_object=3, goal_shapes=("random", "N", "square", "N")) == plan
    assert plan.goal_shapes == ("N", "random", "square")
    assert "goal_shapes" not in GenerationPlan().to_json()
    assert all(t.goal_shapes is None for t in GenerationPlan(tasks_per_object=3).tasks())
    # same seeds either way: the shapes change what each seed draws, not which seeds
    assert [t.seed for t in plan.tasks()] == [t.seed for t in GenerationPlan(tasks_per_object=3).tasks()]
    for kwargs, reason in (
        ({"goal_shapes": ("N",)}, "none of the ring's shapes"),
        ({"goal_shapes": ("N", "star"), "objects": ("rope",)}, r"\['star'\] belong to none"),
        ({"goal_shapes": ()}, "at least one shape"),
    ):
        with pytest.raises(ValueError, match=reason):
            GenerationPlan(**kwargs)


def test_bead_colors_reach_every_task_and_only_a_marked_plan_records_them():
    """A default plan's JSON stays as before marked beads existed (older staging folders resume),
    a hue plan round-trips and is another plan on the same seeds, and a typo is refused."""
    hue = GenerationPlan(tasks_per_object=3, bead_colors="hue")
    assert {t.bead_colors for t in hue.tasks()} == {"hue"}
    assert {t.bead_colors for t in GenerationPlan(tasks_per_object=3).tasks()} == {"uniform"}
    assert "bead_colors" not in GenerationPlan().to_json() and hue.to_json()["bead_colors"] == "hue"
    assert GenerationPlan.from_json(json.loads(json.dumps(hue.to_json()))) == hue
    assert hue != GenerationPlan(tasks_per_object=3)
    assert [t.seed for t in hue.tasks()] == [t.seed for t in GenerationPlan(tasks_per_object=3).tasks()]
    with pytest.raises(ValueError, match="--bead-colors must be one of"):
        GenerationPlan(bead_colors="rainbow")


def test_parse_range():
    assert parse_range(None, 10) == range(10)
    assert parse_range("2:5", 10) == range(2, 5)
    assert parse_range(":4", 10) == range(0, 4)
    for bad in ("5:2", "0:11", "x", "1:2:3", "-1:3"):
        with pytest.raises(ValueError):
            parse_range(bad, 10)


def test_imitation_error_is_distance_over_diagonal():
    e = imitation_error(np.array([[0.0, 0.0], [3.0, 4.0]]), np.array([[0.0, 0.0], [0.0, 0.0]]), 30, 40)
    assert e[0] == 0
    assert e[1] == pytest.approx(5 / 50)
    with pytest.raises(ValueError):
        imitation_error(np.zeros((2, 2)), np.zeros((3, 2)), 10, 10)


def test_wilson_interval():
    lo, hi = wilson_interval(73, 100)
    assert lo < 0.73 < hi
    assert lo == pytest.approx(0.636, abs=2e-3) and hi == pytest.approx(0.807, abs=2e-3)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0 and 0.2 < hi < 0.35
    lo, hi = wilson_interval(10, 10)
    assert hi == pytest.approx(1.0) and 0.65 < lo < 0.8
    with pytest.raises(ValueError):
        wilson_interval(11, 10)


def test_mcnemar_exact_p():
    assert mcnemar_exact_p(0, 0) == 1.0
    assert mcnemar_exact_p(5, 5) == 1.0
    assert mcnemar_exact_p(10, 0) == pytest.approx(2 / 1024)
    assert mcnemar_exact_p(2, 8) == pytest.approx(2 * (1 + 10 + 45) / 1024)
    assert mcnemar_exact_p(8, 2) == mcnemar_exact_p(2, 8)
    assert mcnemar_exact_p(32, 12) < 0.01 < mcnemar_exact_p(14, 8)
    with pytest.raises(ValueError):
        mcnemar_exact_p(-1, 3)


def test_paired_success_counts_only_the_discordant_tasks():
    a = [True, True, False, False, True]
    b = [True, False, True, False, False]
    pair = paired_success(a, b)
    assert (pair["both"], pair["only_a"], pair["only_b"]) == (1, 2, 1)
    assert (pair["a_successes"], pair["b_successes"], pair["n_tasks"]) == (3, 2, 5)
    assert pair["p_value"] == pytest.approx(mcnemar_exact_p(2, 1))
    with pytest.raises(ValueError):
        paired_success(a, b[:-1])


def test_paired_error_difference_tests_episodes_not_frames():
    rng = np.random.default_rng(1)
    episodes = np.repeat(np.arange(20), 5)  # 20 episodes of 5 frames
    b = rng.uniform(0.02, 0.08, size=episodes.size)
    # the same errors: no difference, nothing to reject
    same = paired_error_difference(b, b, episodes, resamples=2000)
    assert same["difference"] == 0 and same["p_value"] == 1.0
    assert (same["n_frames"], same["n_groups"]) == (100, 20)
    # a run 0.01 closer on every frame: the whole interval below zero, a small p
    better = paired_error_difference(b - 0.01, b, episodes, resamples=2000)
    assert better["difference"] == pytest.approx(-0.01)
    assert better["ci95_high"] < 0 and better["p_value"] < 0.01
    # no sign flip of 20 episodes reaches it: the permutation p-value's floor, 1 / (resamples + 1)
    assert better["p_value"] == pytest.approx(1 / 2001)
    # episodes of unequal length: the difference is over frames (as the imitation error is),
    # not a mean of episode means (1 / 4, not 1 / 2)
    uneven = paired_error_difference([1.0, 0, 0, 0], [0.0] * 4, [0, 1, 1, 1], resamples=100)
    assert uneven["difference"] == pytest.approx(0.25) and uneven["n_groups"] == 2
    assert better["mean_a"] == pytest.approx(b.mean() - 0.01) and better["mean_b"] == pytest.approx(b.mean())
    # the same mean difference from one episode alone: its 5 frames are one unit, so no evidence
    lucky = b.copy()
    lucky[episodes == 3] -= 0.2
    one = paired_error_difference(lucky, b, episodes, resamples=2000)
    assert one["difference"] == pytest.approx(-0.01)
    assert one["p_value"] > 0.5 and one["ci95_high"] == pytest.approx(0.0)
    # reproducible from its seed
    assert paired_error_difference(lucky, b, episodes, resamples=500, seed=3) == paired_error_difference(
        lucky, b, episodes, resamples=500, seed=3
    )
    with pytest.raises(ValueError, match="one length"):
        paired_error_difference(b, b[:-1], episodes)
    with pytest.raises(ValueError, match="two groups"):
        paired_error_difference(b, b, np.zeros_like(episodes))
    with pytest.raises(ValueError, match="resamples"):
        paired_error_difference(b, b, episodes, resamples=0)


def _fake_results():
    return {
        "graph_transporter": {
            "rope": {
                "e_pick": 0.02,
                "e_place": 0.01,
                "success_rate": 0.9,
                "n_tasks": 10,
                "successes": 9,
                "mean_actions_successful": 7.5,
            },
            "ring": {
                "e_pick": 0.03,
                "e_place": 0.02,
                "success_rate": 0.5,
                "n_tasks": 10,
                "successes": 5,
                "mean_actions_successful": 12.0,
            },
        },
        "baseline": {"rope": {"e_pick": 0.05, "e_place": 0.04}},
    }


def test_results_writer(tmp_path):
    json_path, md_path = write_results(_fake_results(), {"command": "graph-transporter reproduce"}, tmp_path)
    data = json.loads(json_path.read_text())
    assert set(data) == {"graph_transporter", "baseline"}
    rope = data["graph_transporter"]["rope"]
    assert {"e_pick", "e_place", "success_rate", "n_tasks"} <= set(rope)
    # Wilson's 95 % interval of 9 of 10, worked out by hand: (0.9 + z^2/20 -+ z sqrt(0.009 +
    # z^2/400)) / (1 + z^2/10), z = 1.96
    assert rope["success_ci95"] == pytest.approx([0.59585, 0.98212], abs=1e-5)
    assert data["baseline"]["rope"]["success_rate"] is None
    md = md_path.read_text()
    assert "| Graph-Transporter | paper | 0.045 | 0.031 | 0.068 | 0.020 |" in md
    assert "| Graph-Transporter | ours | 0.020 | 0.010 | 0.030 | 0.020 |" in md
    assert "| Graph-Transporter | rope | 73 % | 90 % | 60-98 % | 10 | 7.5 |" in md
    assert "| Graph-Transporter | ring | 68 % | 50 % | 24-76 % | 10 | 12.0 |" in md
    assert "graph-transporter reproduce" in results_markdown(
        _fake_results(), {"command": "graph-transporter reproduce"}
    )
    assert math.isclose(results_json(_fake_results())["graph_transporter"]["ring"]["success_rate"], 0.5)

    # The optional diagnostic row: our numbers, and n/a where the paper has none.
    with_gt = {**_fake_results(), "ground_truth_keypoints": _fake_results()["graph_transporter"]}
    md = results_markdown(with_gt, {})
    assert "| Graph-Transporter, simulator keypoints (diagnostic) | paper | n/a | n/a | n/a | n/a |" in md
    assert "| Graph-Transporter, simulator keypoints (diagnostic) | ours | 0.020 | 0.010 |" in md
    assert "## Paired" not in md  # no per-task successes, no paired table


def test_results_markdown_gives_the_imitation_error_per_goal_shape():
    results = _fake_results()
    results["graph_transporter"]["rope"]["by_shape"] = {
        "N": {"e_pick": 0.2, "e_place": 0.3, "n_frames": 12},
        "line": {"e_pick": 0.01, "e_place": 0.02, "n_frames": 5},
    }
    results["baseline"]["rope"]["by_shape"] = {"line": {"e_pick": 0.04, "e_place": 0.05, "n_frames": 5}}
    md = results_markdown(results, {})
    assert "| model | line (5 frames) | N (12 frames) |" in md  # the env's order of the rope's shapes
    assert "| Graph-Transporter | 0.010 / 0.020 | 0.200 / 0.300 |" in md
    assert "| Transporter without graph | 0.040 / 0.050 | n/a |" in md
    assert "per goal shape, ring" not in md  # no errors per shape measured there
    assert "per goal shape" not in results_markdown(_fake_results(), {})


def test_results_markdown_gives_the_success_per_goal_shape():
    results = _fake_results()
    results["graph_transporter"]["ring"]["success_by_shape"] = {
        "circle": {"n_tasks": 4, "successes": 3, "success_rate": 0.75},
        "moved": {"n_tasks": 2, "successes": 0, "success_rate": 0.0},
        "random": {"n_tasks": 1, "successes": 1, "success_rate": 1.0},
    }
    moved = {"n_tasks": 2, "successes": 1, "success_rate": 0.5}
    results["baseline"]["ring"] = {"success_by_shape": {"moved": moved}}
    md = results_markdown(results, {})
    assert "## Success per goal shape, ring" in md
    # the env's order of the ring's shapes
    assert "| model | circle (4 tasks) | moved (2 tasks) | random (1 task) |" in md
    assert "| Graph-Transporter | 3 (75 %) | 0 (0 %) | 1 (100 %) |" in md
    assert "| Transporter without graph | n/a | 1 (50 %) | n/a |" in md
    assert "Success per goal shape, rope" not in md
    assert "Success per goal shape" not in results_markdown(_fake_results(), {})


def test_success_per_goal_shape_counts_each_tasks_shape():
    from lerobot_graph_transporter.evaluation.checkpoint import success_by_shape

    ok = [True, False, True, True, False]
    by_shape = success_by_shape("rope", ok, ["N", "line", "N", "random", "N"])
    assert list(by_shape) == ["line", "N", "random"]  # the env's order; V and L drew no task
    assert by_shape["N"] == {"n_tasks": 3, "successes": 2, "success_rate": 2 / 3}
    assert by_shape["line"]["successes"] == 0 and by_shape["random"]["success_rate"] == 1.0
    with pytest.raises(ValueError, match="5 episodes but 4 goal shapes"):
        success_by_shape("rope", ok, ["N"] * 4)


def test_results_markdown_pairs_models_task_by_task():
    results = _fake_results()
    graph = [True] * 9 + [False]
    results["graph_transporter"]["rope"]["episode_successes"] = graph
    results["baseline"]["rope"] = {
        "success_rate": 0.3,
        "n_tasks": 10,
        "successes": 3,
        "episode_successes": [True] * 2 + [False] * 7 + [True],
    }
    md = results_markdown(results, {})
    assert "## Paired against Graph-Transporter" in md
    p = mcnemar_exact_p(1, 7)
    assert f"| Transporter without graph | rope | 1 | 7 | {p:.3f} |" in md
    assert "| Transporter without graph | ring |" not in md  # nothing to pair on the ring


def _frames(pick: list[float], place: list[float], episodes: list[int]) -> dict:
    return {"pick": pick, "place": place, "episode": episodes, "shape": ["line"] * len(pick)}


def test_paired_errors_test_each_object_by_episode_and_leave_out_what_cannot_be_tested():
    from lerobot_graph_transporter.evaluation.metrics import paired_errors

    episodes = [3, 3, 4, 4, 5]
    reference = {"rope": _frames([0.05] * 5, [0.06] * 5, episodes), "ring": _frames([0.1], [0.1], [9])}
    worse = {"rope": _frames([0.07] * 5, [0.05] * 5, episodes), "ring": _frames([0.2], [0.2], [9])}
    tests = paired_errors(worse, reference, resamples=500)
    assert list(tests) == ["rope"]  # the ring's single test episode gives nothing to test by episode
    assert tests["rope"]["e_pick"]["difference"] == pytest.approx(0.02)
    assert tests["rope"]["e_place"]["difference"] == pytest.approx(-0.01)
    assert tests["rope"]["e_pick"]["n_groups"] == 3 and tests["rope"]["e_pick"]["n_frames"] == 5
    assert paired_errors({"ring": worse["ring"]}, reference, resamples=10) == {}  # no rope frames
    with pytest.raises(ValueError, match="other frames"):
        paired_errors({"rope": _frames([0.07] * 5, [0.05] * 5, [3, 3, 4, 4, 6])}, reference)


def test_results_pair_each_rows_imitation_errors_with_graph_transporters():
    from lerobot_graph_transporter.evaluation.results import PAIRED_ERRORS, add_paired_errors

    episodes = [0, 0, 1, 1, 2, 2, 3, 3]
    graph = _frames([0.02] * 8, [0.05] * 8, episodes)
    baseline = _frames([0.03] * 8, [0.05, 0.04] * 4, episodes)
    results = _fake_results()
    add_paired_errors(
        results,
        {
            "graph_transporter": {"rope": graph},
            "baseline": {"rope": baseline},
            "baseline_tta_rotations": None,
        },
        resamples=2000,
    )
    assert PAIRED_ERRORS not in results["graph_transporter"]["rope"]  # not against itself
    assert "ring" not in results["baseline"] and "baseline_tta_rotations" not in results
    entry = results_json(results)["baseline"]["rope"][PAIRED_ERRORS]
    assert entry["e_pick"]["difference"] == pytest.approx(0.01) and entry["e_pick"]["n_episodes"] == 4
    assert entry["e_pick"]["ci95"] == pytest.approx([0.01, 0.01])
    # each of 4 episodes 0.01 worse: only the 2 of 16 sign flips with one sign for all reach it
    assert 0.09 < entry["e_pick"]["p_value"] < 0.16
    assert entry["e_place"]["difference"] == pytest.approx(-0.005)
    md = results_markdown(results, {})
    assert "## Imitation error paired against Graph-Transporter (the same test frames)" in md
    pick, place = entry["e_pick"], entry["e_place"]
    assert (
        f"| Transporter without graph | rope | +0.0100 (+0.0100 to +0.0100) | {pick['p_value']:.3f} | "
        f"-0.0050 (-0.0050 to -0.0050) | {place['p_value']:.3f} | 8 / 4 |"
    ) in md
    # without per-frame errors of Graph-Transporter there is nothing to pair with
    unpaired = _fake_results()
    add_paired_errors(unpaired, {"graph_transporter": None, "baseline": {"rope": baseline}})
    assert unpaired == _fake_results() and "Imitation error paired" not in results_markdown(unpaired, {})


@pytest.mark.parametrize("figures", [[], ["figures/curve.png"]])
@pytest.mark.parametrize("old_notes", ["", "### Old\n\n- first run"])
def test_replacing_the_notes_renders_what_the_writer_would(figures, old_notes):
    new_notes = "### What this run is\n\n- rerun\n\n## not a section of results.md\n"
    rendered = results_markdown(_fake_results(), {"notes": old_notes, "figures": figures})
    expected = results_markdown(_fake_results(), {"notes": new_notes.strip(), "figures": figures})
    assert replace_notes(rendered, new_notes) == expected
    assert replace_notes(expected, "") == results_markdown(_fake_results(), {"figures": figures})
    assert "first run" not in replace_notes(rendered, new_notes)


def test_reproduce_notes_only_rewrites_the_notes_and_nothing_else(monkeypatch, tmp_path, capsys):
    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.evaluation import reproduce as reproduce_module

    monkeypatch.setattr(reproduce_module, "reproduce", lambda *a, **k: pytest.fail("must not run"))
    args = ["reproduce", "--notes-only", "--results-dir", str(tmp_path)]
    assert cli_main(args) == 2
    assert "reproduce: error: " in (err := capsys.readouterr().err) and "reproduce` first" in err
    write_results(_fake_results(), {"notes": "old analysis"}, tmp_path)
    assert cli_main(args) == 2
    assert f"{NOTES_FILE} does not exist: write the notes there first" in capsys.readouterr().err
    (tmp_path / NOTES_FILE).write_text("new analysis\n")
    assert cli_main(args) == 0
    md = (tmp_path / "results.md").read_text()
    assert md == results_markdown(_fake_results(), {"notes": "new analysis"})
    assert json.loads((tmp_path / "results.json").read_text()) == results_json(_fake_results())


def test_summarize_eval_counts_actions_from_rewards():
    info = {
        "per_task": [
            {"metrics": {"successes": [True, False, True], "sum_rewards": [-5.0, -20.0, -7.0]}},
        ],
        "overall": {"video_paths": ["a.mp4"]},
    }
    s = summarize_eval(info)
    assert s["n_tasks"] == 3 and s["successes"] == 2
    assert s["success_rate"] == pytest.approx(2 / 3)
    assert s["mean_actions_successful"] == pytest.approx(6.0)
    assert s["video_paths"] == ["a.mp4"]
    # 3 episodes at batch 2: the last batch's spare env is rendered too, on a task past the 3
    info["overall"]["video_paths"] = [f"eval_episode_{k}.mp4" for k in range(4)]
    assert summarize_eval(info)["video_paths"] == [f"eval_episode_{k}.mp4" for k in range(3)]
    with pytest.raises(ValueError):
        summarize_eval({"per_task": []})


def test_learning_curve_parses_lerobot_train_logs(tmp_path):
    log = tmp_path / "train.log"
    line = "INFO 2026 lerobot_train.py:641 step:{} smpl:4K ep:40 epch:0.50 loss:{} grdn:3.2 lr:1.0e-04 "
    log.write_text(
        line.format("500", "8.123") + "updt_s:1.2 data_s:0.01 pick_loss:4.0 pick_px_error:20.5\n"
        "noise line\n" + line.format("1K", "2.0") + "\n" + line.format("2K", "1.5") + "\n"
    )
    pts = learning_curve(log)
    # LeRobot rounds 1500 to "2K": steps are counted on from the last exact one
    assert [p["step"] for p in pts] == [500, 1000, 1500]
    assert pts[0]["loss"] == pytest.approx(8.123) and pts[0]["pick_px_error"] == pytest.approx(20.5)
    assert pts[2]["loss"] == pytest.approx(1.5)
    assert learning_curve(tmp_path / "missing.log") == []


def test_stage_times_accumulate_across_resumed_runs(tmp_path):
    from lerobot_graph_transporter.evaluation.reproduce import StageTimes

    times = StageTimes(tmp_path / "timings.json")
    times.add("generate", 60.0)
    times.add("train graph_transporter", 120.0)
    again = StageTimes(tmp_path / "timings.json")  # a resumed run reads what the first one spent
    again.add("train graph_transporter", 60.0)
    assert again.seconds == {"generate": 60.0, "train graph_transporter": 180.0}
    assert again.summary().startswith("4.0 min in all")


def test_keypoint_coverage_on_hand_made_points():
    from lerobot_graph_transporter.evaluation.metrics import keypoint_coverage

    beads = np.array([[0.0, 0.0], [0.0, 10.0], [0.0, 20.0], [0.0, 30.0]])
    on_two = np.array([[0.0, 1.0], [1.0, 20.0], [50.0, 50.0]])  # two on beads, one far away
    coverage, precision = keypoint_coverage(on_two, beads, radius=2.0)
    assert coverage == pytest.approx(0.5) and precision == pytest.approx(2 / 3)
    assert keypoint_coverage(beads, beads, radius=0.1) == (1.0, 1.0)
    # "within the radius" takes it in: a keypoint exactly 2 px from bead 1 covers it
    assert keypoint_coverage(np.array([[0.0, 12.0]]), beads, radius=2.0) == (0.25, 1.0)
    with pytest.raises(ValueError):
        keypoint_coverage(beads[:, :1], beads, radius=1.0)
    with pytest.raises(ValueError):
        keypoint_coverage(beads, beads, radius=0.0)


def test_pipeline_flags_override_only_what_is_given(monkeypatch, tmp_path, capsys):
    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.evaluation import reproduce as reproduce_module

    seen = []
    monkeypatch.setattr(reproduce_module, "reproduce", lambda out, preset, name, *a, **k: seen.append(preset))
    dirs = ["--output-dir", str(tmp_path), "--results-dir", str(tmp_path)]
    assert cli_main(["reproduce", "--steps", "7", *dirs]) == 0
    assert cli_main(["demo", "--output-dir", str(tmp_path)]) == 0
    paper, demo = reproduce_module.PRESETS["paper"], reproduce_module.PRESETS["demo"]
    assert seen[0] == replace(paper, steps=7)
    assert seen[1] == demo
    with pytest.raises(SystemExit):
        cli_main(["reproduce", "--help"])
    assert f"paper {paper.steps}" in capsys.readouterr().out


def _stub_reproduce_stages(monkeypatch) -> tuple:
    """``reproduce`` with its data, detector, training and figures stubbed: the module and the
    list that each training call appends ``(run name, threads)`` to."""
    from types import SimpleNamespace

    from lerobot_graph_transporter.evaluation import reproduce as reproduce_module

    report = SimpleNamespace(already_complete=True, summary=lambda: "reused")
    monkeypatch.setattr(reproduce_module, "generate", lambda *a, **k: report)
    monkeypatch.setattr(reproduce_module, "episodes_of", lambda root, split: [0, 1])
    detector = {
        "policy_flags": ["--policy.detector_path=d"],
        "val": {"bead_coverage": 0.9, "keypoint_precision": 0.9},
    }
    monkeypatch.setattr(reproduce_module, "pretrain_detector", lambda *a, **k: detector)
    trained = []
    monkeypatch.setattr(reproduce_module.lerobot_runs, "trained_steps", lambda run: 0)
    monkeypatch.setattr(
        reproduce_module.lerobot_runs,
        "train",
        lambda train_dir, **k: (
            trained.append((train_dir.name, k["threads"])) or train_dir / "pretrained_model"
        ),
    )
    monkeypatch.setattr(reproduce_module.figures, "make_all", lambda *a, **k: [])
    return reproduce_module, trained


def _fake_measurements(monkeypatch, reproduce_module, solved_for) -> tuple[list, list]:
    """Stand-ins for ``reproduce``'s two measurements: the imitation errors are fixed, and each
    lerobot-eval run solves the tasks ``solved_for(overrides)``. Returns the lists that record
    ``(row key, checkpoint's model, overrides)`` per imitation call and ``(row key, object, thread
    cap)`` per lerobot-eval run."""
    rows, runs = [], []

    def imitation(checkpoint, root, repo_id, cache, overrides, **kw):
        rows.append((cache.stem, checkpoint.parent.name, overrides))
        return {obj: {"e_pick": 0.05, "e_place": 0.04} for obj in ("rope", "ring")}

    def held_out(checkpoint, obj, out, overrides, threads, **kw):
        runs.append((out.parent.name, obj, threads))
        solved = solved_for(overrides)
        return {
            "success_rate": sum(solved) / len(solved),
            "n_tasks": len(solved),
            "successes": sum(solved),
            "episode_successes": solved,
            "mean_actions_successful": 5.0,
        }

    monkeypatch.setattr(reproduce_module, "imitation_errors", imitation)
    monkeypatch.setattr(reproduce_module, "held_out_success", held_out)
    return rows, runs


def _demo_reproduce(reproduce_module, tmp_path, **options) -> dict:
    """``reproduce`` at the demo preset into ``tmp_path``'s out/ and results/, quietly."""
    preset = reproduce_module.PRESETS["demo"]
    return reproduce_module.reproduce(
        tmp_path / "out", preset, "demo", tmp_path / "results", progress=False, **options
    )


def test_reproduce_adds_a_row_per_inference_masks_setting_of_the_same_checkpoint(monkeypatch, tmp_path):
    """The extra rows re-evaluate the trained Graph-Transporter (no training) with the override,
    each in its own caches, and reach results.json/md and the paired table."""
    reproduce_module, trained = _stub_reproduce_stages(monkeypatch)
    # the override solves three more tasks
    calls, runs = _fake_measurements(
        monkeypatch, reproduce_module, lambda overrides: [overrides.inference_masks is not None] * 3 + [True]
    )
    preset = reproduce_module.PRESETS["demo"]
    ours = _demo_reproduce(
        reproduce_module,
        tmp_path,
        inference_mask_rows=("pick_only",),
    )
    # nothing trained for the extra row; the two models side by side, the cores shared out
    threads = max(1, (os.cpu_count() or 1) // 2)
    assert sorted(trained) == [("baseline", threads), ("graph_transporter", threads)]
    assert [(key, model, o.inference_masks) for key, model, o in calls] == [
        ("graph_transporter", "graph_transporter", None),
        ("baseline", "baseline", None),
        ("graph_transporter_goal_mask_off", "graph_transporter", "pick_only"),
    ]
    assert sorted(runs) == sorted((key, obj, threads) for key, _, _ in calls for obj in ("rope", "ring"))
    assert ours["graph_transporter_goal_mask_off"]["rope"]["successes"] == 4
    data = json.loads((tmp_path / "results" / "results.json").read_text())
    assert data["graph_transporter_goal_mask_off"]["ring"]["success_rate"] == 1.0
    md = (tmp_path / "results" / "results.md").read_text()
    title = "Graph-Transporter, goal mask left out when acting (`pick_only`)"
    assert f"| {title} | ours | 0.050 | 0.040 |" in md
    assert f"| {title} | rope | n/a | 100 % |" in md
    assert f"| {title} | rope | 3 | 0 | {mcnemar_exact_p(3, 0):.3f} |" in md
    # every row's success per goal shape of the same tasks, in results.md (not results.json)
    by_shape = ours["graph_transporter_goal_mask_off"]["rope"]["success_by_shape"]
    assert sum(part["successes"] for part in by_shape.values()) == 4
    assert ours["baseline"]["rope"]["success_by_shape"].keys() == by_shape.keys()
    assert "## Success per goal shape, rope" in md and "success_by_shape" not in json.dumps(data)

    # one at a time (--eval-jobs 1): each with every core, as before side by side existed
    runs.clear()
    reproduce_module.reproduce(
        tmp_path / "one",
        replace(preset, eval_jobs=1),
        "demo",
        tmp_path / "results1",
        progress=False,
        inference_mask_rows=("pick_only",),
    )
    assert len(runs) == 6 and {threads for _, _, threads in runs} == {None}
    # a resumed run with one lerobot-eval left runs it with every core
    runs.clear()
    left = ("baseline", "ring")
    monkeypatch.setattr(reproduce_module, "eval_done", lambda out: (out.parent.name, out.name) != left)
    _demo_reproduce(reproduce_module, tmp_path, inference_mask_rows=())
    assert {threads for _, _, threads in runs} == {None}
    with pytest.raises(ValueError, match="unknown inference_masks rows"):
        _demo_reproduce(
            reproduce_module,
            tmp_path,
            inference_mask_rows=("as_trained",),
        )
    with pytest.raises(ValueError, match="train it too"):
        _demo_reproduce(
            reproduce_module,
            tmp_path,
            models=("baseline",),
            inference_mask_rows=("none",),
        )


def test_reproduce_pairs_every_rows_imitation_errors_with_graph_transporters_frames(monkeypatch, tmp_path):
    """The per-frame errors kept beside each imitation cache reach results.json/md as each row's
    difference from Graph-Transporter; the imitation is asked to keep them (``frames``)."""
    from lerobot_graph_transporter.evaluation.checkpoint import frames_record

    reproduce_module, _ = _stub_reproduce_stages(monkeypatch)
    _fake_measurements(monkeypatch, reproduce_module, lambda overrides: [True, False])
    asked = []
    episodes = [0, 0, 1, 2, 2]

    def imitation(checkpoint, root, repo_id, cache, overrides, frames=False, **kw):
        asked.append(frames)
        pick = [0.02] * 5 if checkpoint.parent.name == "graph_transporter" else [0.04] * 5
        per_frame = {"rope": {"pick": pick, "place": [0.05] * 5, "episode": episodes, "shape": ["V"] * 5}}
        cache.parent.mkdir(parents=True, exist_ok=True)
        frames_record(cache).write_text(json.dumps(per_frame))
        return {"rope": {"e_pick": pick[0], "e_place": 0.05}}

    monkeypatch.setattr(reproduce_module, "imitation_errors", imitation)
    ours = _demo_reproduce(
        reproduce_module,
        tmp_path,
        inference_mask_rows=("pick_only",),
    )
    assert asked == [True, True, True]
    key = "imitation_vs_graph_transporter"
    assert key not in ours["graph_transporter"]["rope"]
    # the mask row's errors are the fake's for its checkpoint, Graph-Transporter's: no difference
    assert ours["graph_transporter_goal_mask_off"]["rope"][key]["e_pick"]["difference"] == 0
    data = json.loads((tmp_path / "results" / "results.json").read_text())
    assert data["baseline"]["rope"][key]["e_pick"]["difference"] == pytest.approx(0.02)
    assert data["baseline"]["rope"][key]["e_place"]["difference"] == 0
    assert data["baseline"]["rope"][key]["e_pick"]["n_episodes"] == 3
    md = (tmp_path / "results" / "results.md").read_text()
    assert "| Transporter without graph | rope | +0.0200 (+0.0200 to +0.0200) |" in md


def test_reproduce_adds_a_test_time_augmentation_row_for_every_row(monkeypatch, tmp_path):
    """Each row (every model, each mask row) is evaluated once more with the augmentation, under
    its own key and caches, with its own mask setting kept; the rows reach results.md in order."""
    reproduce_module, trained = _stub_reproduce_stages(monkeypatch)
    calls, runs = _fake_measurements(
        monkeypatch,
        reproduce_module,
        lambda overrides: [overrides.test_time_augmentation is not None] * 2 + [False, True],
    )
    ours = _demo_reproduce(
        reproduce_module,
        tmp_path,
        inference_mask_rows=("pick_only",),
        test_time_augmentation_rows=("dihedral",),
    )
    assert sorted(name for name, _ in trained) == ["baseline", "graph_transporter"]  # none for extra rows
    assert [(key, model, o.inference_masks, o.test_time_augmentation) for key, model, o in calls] == [
        ("graph_transporter", "graph_transporter", None, None),
        ("baseline", "baseline", None, None),
        ("graph_transporter_goal_mask_off", "graph_transporter", "pick_only", None),
        ("graph_transporter_tta_dihedral", "graph_transporter", None, "dihedral"),
        ("baseline_tta_dihedral", "baseline", None, "dihedral"),
        ("graph_transporter_goal_mask_off_tta_dihedral", "graph_transporter", "pick_only", "dihedral"),
    ]
    assert sorted((key, obj) for key, obj, _ in runs) == sorted(
        (key, obj) for key, _, _ in calls for obj in ("rope", "ring")
    )
    assert ours["baseline_tta_dihedral"]["rope"]["successes"] == 3
    data = json.loads((tmp_path / "results" / "results.json").read_text())
    assert data["graph_transporter_goal_mask_off_tta_dihedral"]["ring"]["success_rate"] == 0.75
    md = (tmp_path / "results" / "results.md").read_text()
    suffix = ", test-time augmentation over 8 turns and mirrors (`dihedral`)"
    rows = [line.split(" | ")[0] for line in md.splitlines() if line.split(" | ")[1:2] == ["ours"]]
    assert rows == [
        f"| {t}"
        for t in (
            "Graph-Transporter",
            f"Graph-Transporter{suffix}",
            "Graph-Transporter, goal mask left out when acting (`pick_only`)",
            f"Graph-Transporter, goal mask left out when acting (`pick_only`){suffix}",
            "Transporter without graph",
            f"Transporter without graph{suffix}",
        )
    ]
    assert f"| Transporter without graph{suffix} | rope | n/a | 75 % |" in md
    assert f"| Graph-Transporter{suffix} | rope | 2 | 0 | {mcnemar_exact_p(2, 0):.3f} |" in md
    with pytest.raises(ValueError, match="unknown test_time_augmentation rows"):
        _demo_reproduce(
            reproduce_module,
            tmp_path,
            test_time_augmentation_rows=("none",),
        )


def test_train_options_are_typed_config_fields_checked_for_every_model():
    from lerobot_graph_transporter.evaluation.reproduce import parse_train_options, train_option_args

    options = parse_train_options("se2_augmentation=TRUE, --policy.augmentation_shift_px=4")
    assert options == {"se2_augmentation": True, "augmentation_shift_px": 4}
    assert train_option_args(options) == [
        "--policy.se2_augmentation=true",
        "--policy.augmentation_shift_px=4",
    ]
    for text, message in [
        ("use_graph=false", "set by reproduce itself"),  # what tells the two models apart
        ("train_detector=true", "set by reproduce itself"),
        ("device=cuda", "unknown training option 'device'"),  # lerobot's field, not the model's
        ("se2_augmentation=yes", "expected true or false"),
        ("augmentation_shift_px=four", "augmentation_shift_px"),
        ("augmentation_shift_px=-3", "must be an integer >= 0"),  # the config's own check
        ("inference_masks=pick_only", "for baseline"),  # a mask the baseline does not have
        ("se2_augmentation=true,se2_augmentation=false", "given twice"),
        ("se2_augmentation", "not name=value"),
        (" , ", "no training option"),
    ]:
        with pytest.raises(ValueError, match=message):
            parse_train_options(text)


def test_reproduce_trains_every_model_with_the_train_options_and_keeps_them_with_the_folder(
    monkeypatch, tmp_path
):
    reproduce_module, _ = _stub_reproduce_stages(monkeypatch)
    args = {}
    monkeypatch.setattr(
        reproduce_module.lerobot_runs,
        "train",
        lambda train_dir, **k: (
            args.update({train_dir.name: k["policy_args"], "save_freq": k["save_freq"]})
            or train_dir / "pretrained_model"
        ),
    )
    _fake_measurements(monkeypatch, reproduce_module, lambda overrides: [True, False])
    preset, out, results = reproduce_module.PRESETS["demo"], tmp_path / "out", tmp_path / "results"
    options = {"se2_augmentation": True}
    reproduce_module.reproduce(out, preset, "demo", results, progress=False, train_options=options)
    assert args["baseline"] == ["--policy.use_graph=false", "--policy.se2_augmentation=true"]
    assert args["graph_transporter"] == [
        "--policy.use_graph=true",
        "--policy.se2_augmentation=true",
        "--policy.detector_path=d",
    ]
    assert args["save_freq"] == preset.steps // 4  # a quarter of the run, at most CHECKPOINT_EVERY steps
    assert (
        "Trained beyond the paper, every model alike: `se2_augmentation=true`"
        in (results / "results.md").read_text()
    )
    # resuming the folder: the same options go on, others (or none) are refused before anything runs
    reproduce_module.reproduce(out, preset, "demo", results, progress=False, train_options=dict(options))
    for other in ({}, {"se2_augmentation": False}):
        with pytest.raises(ValueError, match="holds models trained with training options"):
            reproduce_module.reproduce(out, preset, "demo", results, progress=False, train_options=other)
    # a folder from before the file was kept: trained checkpoints there had no options
    legacy = tmp_path / "legacy"
    monkeypatch.setattr(reproduce_module.lerobot_runs, "trained_steps", lambda run: preset.steps)
    with pytest.raises(ValueError, match="trained with training options none"):
        reproduce_module.reproduce(legacy, preset, "demo", results, progress=False, train_options=options)
    reproduce_module.reproduce(legacy, replace(preset, steps=8000), "demo", results, progress=False)
    assert "Trained beyond the paper" not in (results / "results.md").read_text()
    assert args["baseline"] == ["--policy.use_graph=false"]
    assert args["save_freq"] == reproduce_module.CHECKPOINT_EVERY  # long runs lose at most that many


def test_reproduce_cli_passes_train_options_and_rejects_bad_ones(monkeypatch, tmp_path, capsys):
    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.evaluation import reproduce as reproduce_module

    seen = []
    monkeypatch.setattr(reproduce_module, "reproduce", lambda *a, **k: seen.append(k["train_options"]))
    dirs = ["--output-dir", str(tmp_path), "--results-dir", str(tmp_path)]
    assert cli_main(["reproduce", *dirs]) == 0
    assert cli_main(["reproduce", *dirs, "--train-options", "se2_augmentation=true"]) == 0
    assert seen == [{}, {"se2_augmentation": True}]
    with pytest.raises(SystemExit):
        cli_main(["reproduce", *dirs, "--train-options", "use_graph=false"])
    assert "set by reproduce itself" in capsys.readouterr().err


def test_reproduce_cli_asks_for_the_goal_mask_row_unless_told_otherwise(monkeypatch, tmp_path):
    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.evaluation import reproduce as reproduce_module

    rows, tta_rows = [], []
    monkeypatch.setattr(
        reproduce_module,
        "reproduce",
        lambda *a, **k: (
            rows.append(k["inference_mask_rows"]) or tta_rows.append(k["test_time_augmentation_rows"])
        ),
    )
    dirs = ["--output-dir", str(tmp_path), "--results-dir", str(tmp_path)]
    assert cli_main(["reproduce", *dirs]) == 0
    assert cli_main(["demo", "--output-dir", str(tmp_path), "--inference-masks-rows"]) == 0
    assert cli_main(["reproduce", *dirs, "--inference-masks-rows", "none", "pick_only", "none"]) == 0
    assert rows == [("pick_only",), (), ("none", "pick_only")]
    assert cli_main(["reproduce", *dirs, "--test-time-augmentation-rows", "dihedral", "dihedral"]) == 0
    assert tta_rows == [(), (), (), ("dihedral",)]  # none unless asked for
    with pytest.raises(SystemExit):
        cli_main(["reproduce", *dirs, "--inference-masks-rows", "as_trained"])
    with pytest.raises(SystemExit):
        cli_main(["reproduce", *dirs, "--test-time-augmentation-rows", "none"])


def test_fisher_exact_p_on_known_tables():
    from lerobot_graph_transporter.evaluation.metrics import fisher_exact_p

    # Fisher's tea-tasting style table [[1, 9], [11, 3]]: two-sided p = 0.002759 (textbook value).
    assert fisher_exact_p(1, 10, 11, 14) == pytest.approx(0.002759, abs=1e-6)
    assert fisher_exact_p(5, 10, 5, 10) == pytest.approx(1.0)
    assert fisher_exact_p(3, 10, 7, 10) == pytest.approx(fisher_exact_p(7, 10, 3, 10))
    with pytest.raises(ValueError):
        fisher_exact_p(11, 10, 0, 10)


def test_pool_seeds_script_pools_runs_and_pairs_them_run_by_run(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    from lerobot_graph_transporter.evaluation.metrics import fisher_exact_p

    def summary(name, rope, ring):
        path = tmp_path / f"{name}.json"
        runs = {"rope": {"episode_successes": rope}, "ring": {"episode_successes": ring}}
        path.write_text(json.dumps(runs))
        return str(path)

    t, f = True, False
    new = [summary("a0", [t, t, t, f], [t] * 4), summary("a1", [t, t, f, f], [t] * 4)]
    old = [summary("b0", [f, f, t, f], [t] * 4), summary("b1", [f, t, f, t], [t] * 4)]
    other = summary("c", [t, f, f, f], [f] * 4)
    script = Path(__file__).resolve().parent.parent / "scripts" / "pool_seeds.py"
    out = subprocess.run(
        [sys.executable, str(script), f"new={','.join(new)}", f"old={','.join(old)}", f"other={other}"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    # rope: new solves 5/8; against old run by run: run 0 gains 2 loses 0, run 1 gains 1 loses 1.
    assert "| rope | new | 2 | 5 / 8 (62.5 %) |" in out
    assert f"| rope | old | 2 | 3 / 8 (37.5 %) | 14-69 % | 1 / 3, {mcnemar_exact_p(1, 3):.3g} |" in out
    # other has one run: unpaired only.
    assert f"| ring | other | 1 | 0 / 4 (0.0 %) | 0-49 % |  | {fisher_exact_p(0, 4, 8, 8):.3g} |" in out
    bad = subprocess.run([sys.executable, str(script), "new"], capture_output=True, text=True)
    assert bad.returncode != 0 and "LABEL=PATH" in bad.stderr
    # a run of the rope alone (evaluate --objects rope): the rope is pooled, the ring said left out
    rope_only = tmp_path / "rope_only.json"
    rope_only.write_text(json.dumps({"objects": ["rope"], "rope": {"episode_successes": [t, f, f, f]}}))
    one = subprocess.run(
        [sys.executable, str(script), f"new={','.join(new)}", f"rope={rope_only}"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "| rope | rope | 1 | 1 / 4 (25.0 %) |" in one.stdout and "| ring |" not in one.stdout
    assert "ring left out" in one.stderr


def test_side_by_side_gives_runs_already_done_no_share_of_the_cores(monkeypatch, tmp_path):
    """A resumed reproduce whose first model is done trains the other with every core."""
    from lerobot_graph_transporter.evaluation import lerobot_runs

    done = {"graph_transporter": 10, "baseline": 4}
    monkeypatch.setattr(lerobot_runs, "trained_steps", lambda train_dir: done[train_dir.name])
    calls = []
    monkeypatch.setattr(
        lerobot_runs, "train", lambda train_dir, **k: calls.append((train_dir.name, k)) or train_dir
    )
    runs = {name: dict(train_dir=tmp_path / name, steps=10) for name in done}
    assert lerobot_runs.train_side_by_side(runs, jobs=2) == {name: tmp_path / name for name in done}
    assert [k.get("threads") for _, k in calls] == [None, None]  # one job: no cap
    done["graph_transporter"] = 0
    calls.clear()
    lerobot_runs.train_side_by_side(runs, jobs=2)
    assert sorted(name for name, _ in calls) == ["baseline", "graph_transporter"]
    assert {k["threads"] for _, k in calls} == {max(1, (os.cpu_count() or 1) // 2)}


def test_success_vs_actions_legend_shows_titles_without_markdown(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    from lerobot_graph_transporter.evaluation.figures import success_vs_actions

    shown = []
    original = Figure.legend
    monkeypatch.setattr(
        Figure, "legend", lambda self, h, labels, **k: shown.append(labels) or original(self, h, labels, **k)
    )
    row = {"episode_actions": [3, 20], "episode_successes": [True, False]}
    success_vs_actions(
        {"graph_transporter": {"rope": row}, "x": {"rope": row}},
        tmp_path / "s.png",
        titles={"x": "Graph-Transporter, acting with `place_source=chain`"},
    )
    assert shown == [["Graph-Transporter", "Graph-Transporter, acting with place_source=chain"]]


def test_success_vs_actions_draws_one_panel_per_object_and_skips_rows_without_episodes(tmp_path):
    from lerobot_graph_transporter.evaluation.figures import success_vs_actions

    row = {"episode_actions": [3, 20, 5], "episode_successes": [True, False, True]}
    ours = {"graph_transporter": {"rope": row, "ring": row}, "baseline_tta_dihedral": {"rope": row}}
    out = success_vs_actions(ours, tmp_path / "s.png")
    assert out == tmp_path / "s.png" and out.stat().st_size > 1000
    assert success_vs_actions({"baseline": {"rope": {"success_rate": 0.5}}}, tmp_path / "n.png") is None
    assert not (tmp_path / "n.png").exists()


def test_reproduce_rows_re_evaluate_a_trained_model_with_any_inference_settings(monkeypatch, tmp_path):
    """``rows`` rows come after the fixed ones, once each, with exactly their settings (not
    multiplied by the test-time-augmentation rows), under their own keys, caches and titles, and
    reach results.json/md, the paired table and the figures' legend."""
    from lerobot_graph_transporter.inference_overrides import InferenceOverrides

    reproduce_module, trained = _stub_reproduce_stages(monkeypatch)
    legends = []
    monkeypatch.setattr(
        reproduce_module.figures, "make_all", lambda *a, titles, **k: legends.append(titles) or []
    )

    def solved(overrides):  # placing by chain solves two more tasks
        return [overrides.place_source == "chain"] * 2 + [False, True]

    calls, runs = _fake_measurements(monkeypatch, reproduce_module, solved)
    best = InferenceOverrides(inference_masks="pick_only", place_source="chain", chain_links="on_object")
    plain = InferenceOverrides(place_source="chain")
    rows = (("graph_transporter", best), ("baseline", plain), ("graph_transporter", best))
    ours = _demo_reproduce(
        reproduce_module,
        tmp_path,
        inference_mask_rows=(),
        test_time_augmentation_rows=("dihedral",),
        rows=rows,
    )
    graph_key = "graph_transporter_masks_pick_only_place_chain_links_on_object"
    assert [c[0] for c in calls] == [
        "graph_transporter",
        "baseline",
        "graph_transporter_tta_dihedral",
        "baseline_tta_dihedral",
        graph_key,
        "baseline_place_chain",
    ]
    assert calls[4] == (graph_key, "graph_transporter", best)
    assert calls[5][1:3] == ("baseline", plain)
    assert sorted(name for name, _ in trained) == ["baseline", "graph_transporter"]
    assert ours[graph_key]["rope"]["successes"] == 3
    # each kind of row's lerobot-eval runs are one stage, timed apart, after the stage before it
    order = [key for key, _, _ in runs]  # two objects of two rows per stage
    assert [sorted(set(order[i : i + 4])) for i in (0, 4, 8)] == [
        ["baseline", "graph_transporter"],
        ["baseline_tta_dihedral", "graph_transporter_tta_dihedral"],
        ["baseline_place_chain", graph_key],
    ]
    timings = json.loads((tmp_path / "out" / "timings.json").read_text())
    evals = {k: v for k, v in timings.items() if k.startswith("lerobot-eval")}
    assert sorted(evals) == [
        "lerobot-eval",
        "lerobot-eval, --rows rows",
        "lerobot-eval, test-time augmentation rows",
    ]
    # resumed with every run done: nothing runs again (the stand-in reads them) and no time is added
    monkeypatch.setattr(reproduce_module, "eval_done", lambda out: True)
    _demo_reproduce(
        reproduce_module,
        tmp_path,
        inference_mask_rows=(),
        test_time_augmentation_rows=("dihedral",),
        rows=rows,
    )
    assert {
        k: v
        for k, v in json.loads((tmp_path / "out" / "timings.json").read_text()).items()
        if k.startswith("lerobot-eval")
    } == evals
    data = json.loads((tmp_path / "results" / "results.json").read_text())
    assert data["baseline_place_chain"]["ring"]["success_rate"] == 0.75
    md = (tmp_path / "results" / "results.md").read_text()
    title = (
        "Graph-Transporter, acting with `inference_masks=pick_only`, `place_source=chain`, "
        "`chain_links=on_object`"
    )
    order = [line.split(" | ")[0] for line in md.splitlines() if line.split(" | ")[1:2] == ["ours"]]
    assert order[-2:] == [f"| {title}", "| Transporter without graph, acting with `place_source=chain`"]
    assert f"| {title} | rope | n/a | 75 % | " in md
    assert f"| {title} | rope | 2 | 0 | {mcnemar_exact_p(2, 0):.3f} |" in md
    baseline_title = "Transporter without graph, acting with `place_source=chain`"
    assert legends[-1] == {graph_key: title, "baseline_place_chain": baseline_title}


def test_reproduce_refuses_a_row_it_cannot_run_before_training(monkeypatch, tmp_path):
    from lerobot_graph_transporter.inference_overrides import InferenceOverrides

    reproduce_module, trained = _stub_reproduce_stages(monkeypatch)
    preset = reproduce_module.PRESETS["demo"]
    for rows, message in (
        ((("baseline", InferenceOverrides(inference_masks="pick_only")),), "needs use_graph=true"),
        ((("ground_truth_keypoints", InferenceOverrides(place_source="chain")),), "not trained in this run"),
        ((("baseline", InferenceOverrides()),), "gives no setting"),
    ):
        with pytest.raises(ValueError, match=message):
            reproduce_module.reproduce(
                tmp_path / "out", preset, "demo", tmp_path / "results", progress=False, rows=rows
            )
    assert trained == []


def test_reproduce_cli_parses_rows_and_refuses_bad_ones(monkeypatch, tmp_path):
    from lerobot_graph_transporter.cli import main as cli_main
    from lerobot_graph_transporter.evaluation import reproduce as reproduce_module
    from lerobot_graph_transporter.inference_overrides import InferenceOverrides

    seen = []
    monkeypatch.setattr(reproduce_module, "reproduce", lambda *a, **k: seen.append(k["rows"]))
    dirs = ["--output-dir", str(tmp_path), "--results-dir", str(tmp_path)]
    assert cli_main(["reproduce", *dirs]) == 0
    assert (
        cli_main(
            [
                "reproduce",
                *dirs,
                "--rows",
                "graph_transporter:place_source=chain,pick_prior=chain",
                "baseline:--policy.chain_links=on_object",
            ]
        )
        == 0
    )
    assert seen == [
        (),
        (
            ("graph_transporter", InferenceOverrides(place_source="chain", pick_prior="chain")),
            ("baseline", InferenceOverrides(chain_links="on_object")),
        ),
    ]
    for bad in ("place_source=chain", "transformer:place_source=chain", "baseline:place_source=chian"):
        with pytest.raises(SystemExit):
            cli_main(["reproduce", *dirs, "--rows", bad])


def test_the_machine_line_of_results_names_the_simulation_build():
    from gym_deformable.fingerprint import simulation_fingerprint

    from lerobot_graph_transporter.evaluation.reproduce import _machine

    line = _machine()
    assert "cores" in line and "pybullet " in line and "numpy " in line
    assert line.endswith(f"simulation fingerprint {simulation_fingerprint()}")


def test_a_timed_stage_is_on_disk_while_it_runs_and_counts_once_after_an_error(tmp_path):
    """What a killed run keeps: the stage's time so far is in timings.json before the stage ends
    (written every ``every`` seconds); a stage that fails still counts; a resumed run adds to it."""
    from lerobot_graph_transporter.evaluation.reproduce import StageTimes

    path = tmp_path / "timings.json"
    times = StageTimes(path)
    times.add("train", 100.0)
    with times.timing("train", every=0.01):
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not json.loads(path.read_text())["train"] > 100.0:
            time.sleep(0.01)
        during = json.loads(path.read_text())["train"]  # what a kill now would leave
    after = times.seconds["train"]
    assert 100.0 < during <= after < 100.0 + 10 + 1
    with pytest.raises(RuntimeError), StageTimes(path).timing("lerobot-eval", every=60):
        time.sleep(0.05)
        raise RuntimeError("a run failed")
    again = StageTimes(path)
    assert again.seconds["train"] == after and 0.05 <= again.seconds["lerobot-eval"] < 5
    with again.timing("generate", work_left=False):  # only reads what an earlier run made
        time.sleep(0.05)
    assert "generate" not in StageTimes(path).seconds
    assert not list(tmp_path.glob("*.partial"))


def _sidecar(root, episodes):
    (root / "meta").mkdir(parents=True)
    rows = [
        dict(zip(("episode_index", "object", "seed", "split", "goal_shape"), e, strict=True))
        for e in episodes
    ]
    (root / "meta" / "graph_transporter.json").write_text(json.dumps({"episodes": rows}))
    return root


def test_tasks_a_checkpoint_trained_on_are_found_in_another_datasets_split(tmp_path):
    from lerobot_graph_transporter.evaluation.imitation import seen_in_training

    train = _sidecar(
        tmp_path / "train_data",
        [(0, "rope", 10, "train", "line"), (1, "rope", 11, "test", "L"), (2, "ring", 10, "test", "circle")],
    )
    # the same tasks at other indices, one seed under another goal shape, one older row without a shape
    measured = _sidecar(
        tmp_path / "measured",
        [
            (0, "rope", 11, "test", "L"),
            (1, "ring", 10, "test", "circle"),
            (2, "rope", 11, "test", "N"),
            (3, "rope", 10, "test", None),
            (4, "rope", 99, "test", "line"),
            (5, "rope", 10, "val", "line"),
        ],
    )
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    assert seen_in_training(ckpt, measured, "test") == []  # no train_config.json: nothing known

    def trained_on(episodes, root=train):
        (ckpt / "train_config.json").write_text(
            json.dumps({"dataset": {"root": str(root), "episodes": episodes}})
        )
        return seen_in_training(ckpt, measured, "test")

    assert trained_on([0]) == [3]  # rope seed 10, its shape not recorded in the measured row
    assert trained_on([0, 1]) == [0, 3]
    assert trained_on(None) == [0, 1, 3]  # lerobot-train without --dataset.episodes: every split
    assert trained_on(None, root=tmp_path / "gone") == []  # training data no longer here


def test_a_relative_training_root_is_read_from_the_folder_the_training_ran_in(tmp_path, monkeypatch):
    from lerobot_graph_transporter.evaluation.imitation import seen_in_training, training_data

    ran_in = tmp_path / "project"
    _sidecar(ran_in / "outputs" / "data", [(0, "rope", 10, "train", "line")])
    measured = _sidecar(tmp_path / "measured", [(0, "rope", 10, "test", "line")])
    ckpt = ran_in / "outputs" / "train" / "gt" / "checkpoints" / "000010" / "pretrained_model"
    ckpt.mkdir(parents=True)
    recorded = {"output_dir": "outputs/train/gt", "dataset": {"root": "outputs/data", "episodes": None}}
    (ckpt / "train_config.json").write_text(json.dumps(recorded))
    monkeypatch.chdir(tmp_path)  # not where lerobot-train ran: outputs/data does not resolve from here
    assert training_data(ckpt) == (ran_in / "outputs" / "data", None)
    assert seen_in_training(ckpt, measured, "test") == [0]
    # a checkpoint moved out of its run folder: read from here, as before, and not found
    moved = tmp_path / "moved"
    moved.mkdir()
    (moved / "train_config.json").write_text(json.dumps(recorded))
    assert training_data(moved) == (Path("outputs/data"), None)
    assert seen_in_training(moved, measured, "test") == []


def test_a_checkpoint_trained_on_a_repo_id_alone_is_checked_against_this_machines_copy(tmp_path, monkeypatch):
    from lerobot.utils import constants

    from lerobot_graph_transporter.evaluation.imitation import seen_in_training, training_data

    home = tmp_path / "lerobot_home"
    monkeypatch.setattr(constants, "HF_LEROBOT_HOME", home)
    monkeypatch.setattr(constants, "HF_LEROBOT_HUB_CACHE", home / "hub")
    measured = _sidecar(tmp_path / "measured", [(0, "rope", 10, "test", "line")])
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()

    def trained_on(repo_id, revision=None):
        dataset = {"repo_id": repo_id, "root": None, "episodes": None, "revision": revision}
        (ckpt / "train_config.json").write_text(json.dumps({"dataset": dataset}))
        return training_data(ckpt), seen_in_training(ckpt, measured, "test")

    assert trained_on("someone/rope_demos") == (None, [])  # no copy here: nothing known
    # LeRobot's Hub cache: the snapshot its codebase-version tag points at
    repo = home / "hub" / "datasets--someone--rope_demos"
    snapshot = repo / "snapshots" / ("ab" * 20)
    _sidecar(snapshot, [(0, "rope", 10, "train", "line")])
    (repo / "refs").mkdir()
    (repo / "refs" / "v3.0").write_text("ab" * 20)
    assert trained_on("someone/rope_demos") == ((snapshot, None), [0])
    assert trained_on("someone/rope_demos", revision="v2.1") == (None, [])  # another revision: not here
    # a local copy under $HF_LEROBOT_HOME/<repo_id> comes first, as in LeRobot
    local = _sidecar(home / "someone" / "rope_demos", [(0, "rope", 11, "train", "line")])
    assert trained_on("someone/rope_demos") == ((local, None), [])
    assert trained_on("not a repo id!") == (None, [])


def test_reproduce_hands_each_preset_field_to_its_own_stage(monkeypatch, tmp_path):
    """A preset whose fields all differ: each reaches the stage it is for and no other field
    stands in for it; above all the held-out tasks start at ``eval_seed``, not at the training
    ``seed``, both in lerobot-eval and in the goal shapes drawn for its tasks."""

    from lerobot_graph_transporter.evaluation.protocol import Preset

    reproduce_module, _ = _stub_reproduce_stages(monkeypatch)
    _fake_measurements(monkeypatch, reproduce_module, lambda overrides: [True])
    preset = Preset(
        tasks_per_object=3,
        steps=40,
        batch_size=5,
        eval_episodes=6,
        detector_steps=7,
        workers=8,
        train_jobs=1,
        eval_jobs=1,
        eval_batch_size=9,
        seed=10,
        eval_seed=11,
    )
    seen: dict[str, set] = {stage: set() for stage in ("generate", "detector", "train", "eval", "shapes")}

    def record(stage: str, owner, name: str, fields) -> None:
        """Wrap the stand-in to keep the fields it was given."""
        stand_in = getattr(owner, name)

        def recording(*args, **kwargs):
            seen[stage].add(fields(*args, **kwargs))
            return stand_in(*args, **kwargs)

        monkeypatch.setattr(owner, name, recording)

    record(
        "generate",
        reproduce_module,
        "generate",
        lambda root, repo_id, plan, workers, **k: (plan.tasks_per_object, plan.seed, workers),
    )
    record(
        "detector",
        reproduce_module,
        "pretrain_detector",
        lambda root, repo_id, output, settings, **k: (settings.steps, settings.seed),
    )
    record(
        "train",
        reproduce_module.lerobot_runs,
        "train",
        lambda train_dir, steps, batch_size, seed, **k: (steps, batch_size, seed),
    )
    record(
        "eval",
        reproduce_module,
        "held_out_success",
        lambda checkpoint, obj, out, eval_episodes, seed, eval_batch_size, **k: (
            eval_episodes,
            seed,
            eval_batch_size,
        ),
    )
    monkeypatch.setattr(reproduce_module, "add_success_by_shape", lambda obj, out, summary, **k: summary)
    # the real default is EVAL_SEED: a call without the preset's seed shows as None
    record("shapes", reproduce_module, "add_success_by_shape", lambda obj, out, summary, seed=None, **k: seed)
    reproduce_module.reproduce(tmp_path / "out", preset, "fields", tmp_path / "results", progress=False)
    assert seen == {
        "generate": {(3, 10, 8)},
        "detector": {(7, 10)},
        "train": {(40, 5, 10)},
        "eval": {(6, 11, 9)},
        "shapes": {11},
    }


def test_preset_overrides_refuse_counts_below_one_but_take_any_seed():
    """A zero count (``--steps 0``, ``--eval-episodes 0``) would run a stage on nothing and report it;
    a seed of 0 is a seed like any other."""
    from lerobot_graph_transporter.evaluation.reproduce import PRESETS, preset_with_overrides

    assert preset_with_overrides("demo", steps=None, seed=0) == replace(PRESETS["demo"], seed=0)
    for field in ("steps", "eval_episodes", "workers", "eval_jobs"):
        with pytest.raises(ValueError, match=f"--{field.replace('_', '-')} must be >= 1, got 0"):
            preset_with_overrides("demo", **{field: 0})
    with pytest.raises(ValueError, match="unknown preset 'dmeo'"):
        preset_with_overrides("dmeo")


def test_each_objects_env_task_is_that_objects_env():
    """``ENV_TASKS`` names the env lerobot-eval runs for an object's results row: the rope's is
    the open chain of 24 beads, the ring's the closed one of 32."""
    import gymnasium as gym
    from gym_deformable import tasks

    from lerobot_graph_transporter.evaluation.protocol import ENV_TASKS

    assert sorted(ENV_TASKS) == ["ring", "rope"]
    for obj, beads in (("rope", tasks.ROPE_BEADS), ("ring", tasks.RING_BEADS)):
        env = gym.make(f"gym_deformable/{ENV_TASKS[obj]}", disable_env_checker=True)
        assert (env.unwrapped.is_ring, env.unwrapped.n_beads) == (obj == "ring", beads)
        env.close()
