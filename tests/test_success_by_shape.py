"""scripts/success_by_shape.py: task i of an evaluation is the env reset with seed + i."""

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import gym_deformable  # noqa: F401
import gymnasium as gym

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "success_by_shape.py"


def _shapes(task_id: str, seeds: range) -> list[str]:
    env = gym.make(task_id).unwrapped
    shapes = []
    for seed in seeds:
        env.reset(seed=seed)
        shapes.append(env.task_plan.shape)
    env.close()
    return shapes


def test_successes_are_counted_per_goal_shape_of_each_tasks_seed(tmp_path):
    rope_ok = [True, False, True, True, False, True]
    ring_ok = [False, True, True, False, True, True]
    # Two task sets of one checkpoint, pooled: seeds 100000.. and 200000.. (3 tasks each).
    parts = []
    for k, seed in enumerate((100000, 200000)):
        path = tmp_path / f"part{k}.json"
        rope = {"episode_successes": rope_ok[3 * k : 3 * k + 3]}
        ring = {"episode_successes": ring_ok[3 * k : 3 * k + 3]}
        path.write_text(json.dumps({"seed": seed, "rope": rope, "ring": ring}))
        parts.append(str(path))

    out = subprocess.run(
        [sys.executable, str(SCRIPT), f"pooled={','.join(parts)}"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout

    for obj, task_id, ok in (
        ("rope", "gym_deformable/Rope-v0", rope_ok),
        ("ring", "gym_deformable/RopeRing-v0", ring_ok),
    ):
        shapes = _shapes(task_id, range(100000, 100003)) + _shapes(task_id, range(200000, 200003))
        tasks, solved = Counter(shapes), Counter(s for s, good in zip(shapes, ok, strict=True) if good)
        rows = [line for line in out.splitlines() if line.startswith(f"| {obj} |")]
        assert len(rows) == len(tasks)
        for shape, n in tasks.items():
            assert f"| {obj} | {shape} | {n} | {solved[shape]} ({solved[shape] / n:.0%}) |" in rows


def test_a_run_on_some_goal_shapes_is_counted_on_those_shapes(tmp_path):
    """An `evaluate --goal-shapes V N` summary: its tasks are the shaped env's draws on the seeds,
    so the script counts them there (a plain env's shapes would be other ones), and it refuses to
    set that run beside one on the usual tasks."""
    ok = [True, False, True, True]
    path = tmp_path / "shaped.json"
    rope = {"episode_successes": ok, "goal_shapes": ["V", "N"]}
    path.write_text(json.dumps({"seed": 100000, "rope": rope}))
    out = subprocess.run(
        [sys.executable, str(SCRIPT), f"shaped={path}"], capture_output=True, text=True, check=True
    ).stdout
    env = gym.make("gym_deformable/Rope-v0", goal_shapes=["V", "N"]).unwrapped
    shapes = []
    for seed in range(100000, 100004):
        env.reset(seed=seed)
        shapes.append(env.task_plan.shape)
    env.close()
    tasks, solved = Counter(shapes), Counter(s for s, good in zip(shapes, ok, strict=True) if good)
    rows = [line for line in out.splitlines() if line.startswith("| rope |")]
    assert set(tasks) <= {"V", "N"} and len(rows) == len(tasks)
    for shape, n in tasks.items():
        assert f"| rope | {shape} | {n} | {solved[shape]} ({solved[shape] / n:.0%}) |" in rows
    plain = tmp_path / "plain.json"
    plain.write_text(json.dumps({"seed": 100000, "rope": {"episode_successes": ok}}))
    bad = subprocess.run(
        [sys.executable, str(SCRIPT), f"a={plain}", f"b={path}"], capture_output=True, text=True
    )
    assert bad.returncode != 0 and "goal shapes differ" in bad.stderr


def test_runs_on_different_tasks_are_refused(tmp_path):
    def summary(name, seed):
        path = tmp_path / f"{name}.json"
        runs = {"rope": {"episode_successes": [True]}, "ring": {"episode_successes": [False]}}
        path.write_text(json.dumps({"seed": seed, **runs}))
        return f"{name}={path}"

    bad = subprocess.run(
        [sys.executable, str(SCRIPT), summary("a", 100000), summary("b", 200000)],
        capture_output=True,
        text=True,
    )
    assert bad.returncode != 0 and "other tasks" in bad.stderr
    malformed = subprocess.run([sys.executable, str(SCRIPT), "a"], capture_output=True, text=True)
    assert malformed.returncode != 0 and "LABEL=PATH" in malformed.stderr


def test_sequence_lengths_are_broken_down_by_each_episodes_task_plan(tiny_dataset, tmp_path):
    from lerobot_graph_transporter.demonstrations.generate import load_sidecar

    script = SCRIPT.parent / "sequence_lengths_by_shape.py"
    out = subprocess.run(
        [sys.executable, str(script), str(tiny_dataset)], capture_output=True, text=True, check=True
    ).stdout
    shape_table, count_table = out.strip().split("\n\n")
    episodes = load_sidecar(tiny_dataset)["episodes"]
    for obj, task_id in (("rope", "gym_deformable/Rope-v0"), ("ring", "gym_deformable/RopeRing-v0")):
        mine = [e for e in episodes if e["object"] == obj]
        env = gym.make(task_id).unwrapped
        plans = []
        for e in mine:
            env.reset(seed=e["seed"])
            plans.append((env.task_plan.shape, env.task_plan.n_perturbations, e["n_actions"]))
        env.close()
        for shape in {p[0] for p in plans}:
            lengths = [n for s, _, n in plans if s == shape]
            row = f"| {obj} | {shape} | {len(lengths)} | {sum(lengths) / len(lengths):.2f} |"
            assert row in shape_table, row
        for count in {p[1] for p in plans}:
            lengths = [n for _, c, n in plans if c == count]
            assert f"| {obj} | {count:02d} | {len(lengths)} |" in count_table
        assert sum(f"| {obj} |" in line for line in shape_table.splitlines()) == len({p[0] for p in plans})
    empty = subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True, text=True)
    assert empty.returncode != 0 and "not a dataset made by" in empty.stderr


def test_a_run_of_one_object_gets_that_objects_rows_only(tmp_path):
    path = tmp_path / "rope_only.json"
    rope = {"episode_successes": [True, False]}
    path.write_text(json.dumps({"seed": 100000, "objects": ["rope"], "rope": rope}))
    out = subprocess.run(
        [sys.executable, str(SCRIPT), f"rope={path}"], capture_output=True, text=True, check=True
    ).stdout
    rows = [line for line in out.splitlines() if line.startswith("| r")]
    assert rows and all(line.startswith("| rope |") for line in rows)
    shapes = Counter(_shapes("gym_deformable/Rope-v0", range(100000, 100002)))
    assert sum(int(line.split("|")[3]) for line in rows) == sum(shapes.values()) == 2
