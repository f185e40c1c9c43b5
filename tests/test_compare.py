"""`graph-transporter compare` on hand-made summaries: the counts, refusals and pairings a reader
takes from its tables, without the tiny checkpoint (those runs are in test_end_to_end.py)."""

from __future__ import annotations

import json
from pathlib import Path


def _summary(folder: Path, label: str, successes: list[bool], rope: dict | None = None, **extra) -> str:
    """A hand-made evaluate summary.json of the rope alone (``rope``: more of its fields), as
    compare's ``LABEL=PATH`` argument."""
    folder.mkdir(parents=True, exist_ok=True)
    summary = {"objects": ["rope"], **extra, "rope": {"episode_successes": successes, **(rope or {})}}
    (folder / f"{label}.json").write_text(json.dumps(summary))
    return f"{label}={folder / f'{label}.json'}"


def test_compare_counts_the_runs_successes_and_which_tasks_each_solved_alone(tmp_path, capsys):
    """The figures are the run's own, not the reference's: successes, the tasks only the run solved,
    those only the reference solved and the exact McNemar p, counted here by hand."""
    from math import comb

    from lerobot_graph_transporter.cli import main as cli_main

    reference = [False, False, False, False, False, True, True]
    run = [True, True, True, True, True, True, False]  # 5 tasks solved by it alone, 1 by the reference
    runs = [_summary(tmp_path, "ref", reference), _summary(tmp_path, "run", run)]
    assert cli_main(["compare", *runs]) == 0
    table = capsys.readouterr().out
    p = 2 * (comb(6, 0) + comb(6, 1)) / 2**6  # two-sided exact binomial on the 6 discordant tasks
    assert "| rope | ref (reference) | 2 / 7 | | | |" in table
    assert f"| rope | run | 6 / 7 | 5 | 1 | {p:.3f} |" in table


def test_compare_refuses_one_run_a_run_without_task_successes_and_another_seed(tmp_path, capsys):
    """Each is a comparison that would mislead or crash: nothing to pair with, a file with no
    per-task successes (a traceback before), or tasks drawn from other seeds. Another lerobot-eval
    batch size is paired: the tasks are the same (the slow lerobot-eval test shows the episodes are)."""
    from lerobot_graph_transporter.cli import main as cli_main

    a = _summary(tmp_path, "a", [True, False], seed=100_000, eval_batch_size=2)
    b = _summary(tmp_path, "b", [True, True], seed=100_000, eval_batch_size=4)
    other_seed = _summary(tmp_path, "s", [True, True], seed=7, eval_batch_size=2)
    assert cli_main(["compare", a]) == 2
    assert "compare needs at least two LABEL=PATH runs" in capsys.readouterr().err
    assert cli_main(["compare", a, other_seed]) == 2
    assert "s and a ran on different tasks (seed 7 vs 100000)" in capsys.readouterr().err
    assert cli_main(["compare", a, b]) == 0
    assert "| rope | b | 2 / 2 | 1 | 0 | 1.000 |" in capsys.readouterr().out
    counts = tmp_path / "counts.json"
    counts.write_text(json.dumps({"objects": ["rope"], "rope": {"n_tasks": 2, "successes": 1}}))
    assert cli_main(["compare", a, f"c={counts}"]) == 2
    assert f"c: {counts} has no per-task successes for rope" in capsys.readouterr().err


def test_compare_pairs_the_imitation_errors_of_the_runs_goal_shapes_frames_alone(tmp_path, capsys):
    """Runs evaluated with --goal-shapes V keep the errors of every frame of the split; compare
    pairs those of V's frames only (the N episode's large errors would swamp the difference)."""
    from lerobot_graph_transporter.cli import main as cli_main

    shapes, episodes = ["V", "V", "V", "N", "N"], [0, 0, 1, 2, 2]
    picks = {"ref": [0.02, 0.04, 0.06, 0.5, 0.5], "run": [0.01, 0.03, 0.05, 0.1, 0.1]}
    runs = []
    for label, pick in picks.items():
        frames = {"rope": {"pick": pick, "place": [0.05] * 5, "episode": episodes, "shape": shapes}}
        (tmp_path / label).mkdir()
        (tmp_path / label / "imitation_test.frames.json").write_text(json.dumps(frames))
        cache = "imitation_test.json"
        runs.append(_summary(tmp_path / label, label, [True], {"goal_shapes": ["V"]}, imitation_cache=cache))
    assert cli_main(["compare", *runs]) == 0
    out = capsys.readouterr().out
    # V's frames: run 0.01 0.03 0.05 (mean 0.03), ref 0.02 0.04 0.06 (0.04), each 0.01 closer
    row = next(line for line in out.splitlines() if line.startswith("| rope | e_pick | "))
    assert row.startswith("| rope | e_pick | run 0.0300 | ref 0.0400 | -0.0100 (-0.0100 to -0.0100) |")
    assert row.endswith("| 3 / 2 |")


def test_compare_warns_when_the_runs_episodes_came_from_another_simulation_build(tmp_path, capsys):
    """The same seeds on another pybullet or numpy build give other episodes: the pairs are then
    two draws per task, said on stderr (not refused); runs of one build, or one without a
    recorded fingerprint, are paired without it."""
    from lerobot_graph_transporter.cli import main as cli_main

    def run(label: str, fingerprint: str | None) -> str:
        recorded = {} if fingerprint is None else {"simulation_fingerprint": fingerprint}
        return _summary(tmp_path, label, [True, False], recorded)

    assert cli_main(["compare", run("a", "0123"), run("b", "4567")]) == 0
    assert "warning: b on rope ran on another simulation build than a" in capsys.readouterr().err
    for other in (run("c", "0123"), run("d", None)):
        assert cli_main(["compare", run("a", "0123"), other]) == 0
        assert "warning" not in capsys.readouterr().err
