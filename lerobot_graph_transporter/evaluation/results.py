"""Writing the reproduction's results: ``results.json`` and ``results.md`` beside the paper's."""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_graph_transporter.atomic_files import write_text_atomically
from lerobot_graph_transporter.evaluation.lerobot_runs import policy_flags
from lerobot_graph_transporter.evaluation.metrics import paired_errors, paired_success, wilson_interval

INFERENCE_MASK_ROWS = {
    "pick_only": "graph_transporter_goal_mask_off",
    "none": "graph_transporter_masks_off",
}
"""``inference_masks`` setting -> results key of the Graph-Transporter checkpoint evaluated with it
(the same trained model acting without the goal mask, or without both; docs/benchmarks.md §3)."""
TEST_TIME_AUGMENTATION_ROWS = {
    "rotations": "test-time augmentation over 4 turns (`rotations`)",
    "dihedral": "test-time augmentation over 8 turns and mirrors (`dihedral`)",
}
"""``test_time_augmentation`` setting -> title addition of a row that re-evaluates a trained model
with it (the same weights; docs/benchmarks.md section 3); its key is ``augmented_key``'s."""


def augmented_key(key: str, setting: str) -> str:
    """Results key of row ``key`` re-evaluated with test-time augmentation ``setting``."""
    return f"{key}_tta_{setting}"


_BASE_MODELS = ("graph_transporter", *INFERENCE_MASK_ROWS.values(), "baseline", "ground_truth_keypoints")
MODELS = tuple(
    key
    for model in _BASE_MODELS
    for key in (model, *(augmented_key(model, s) for s in TEST_TIME_AUGMENTATION_ROWS))
)
"""Every fixed results key in table order: each model, then its test-time-augmentation rows.
Rows of ``reproduce --rows`` (``override_key``) follow them in the order asked for."""
OBJECTS = ("rope", "ring")
MODEL_TITLES = {
    "graph_transporter": "Graph-Transporter",
    "graph_transporter_goal_mask_off": "Graph-Transporter, goal mask left out when acting (`pick_only`)",
    "graph_transporter_masks_off": "Graph-Transporter, both masks left out when acting (`none`)",
    "baseline": "Transporter without graph",
    "ground_truth_keypoints": "Graph-Transporter, simulator keypoints (diagnostic)",
}
MODEL_TITLES.update(
    {
        augmented_key(model, setting): f"{MODEL_TITLES[model]}, {title}"
        for model in _BASE_MODELS
        for setting, title in TEST_TIME_AUGMENTATION_ROWS.items()
    }
)


def override_key(model: str, overrides) -> str:
    """Results key of trained ``model`` acting with ``InferenceOverrides`` ``overrides`` (a
    ``reproduce --rows`` row): the model's key and the settings' file suffix."""
    return f"{model}{overrides.suffix()}"


def override_title(model: str, overrides) -> str:
    """Table title of that row: the model's, and the settings it acts with."""
    settings = ", ".join(f"`{name}={value}`" for name, value in overrides.given().items())
    return f"{MODEL_TITLES[model]}, acting with {settings}"


def row_order(keys) -> list[str]:
    """``keys`` in table order: the fixed rows (``MODELS``), then the others as given."""
    keys = list(keys)
    return [k for k in MODELS if k in keys] + [k for k in keys if k not in MODELS]


NOTES_FILE = "results_notes.md"
"""Optional file beside results.md whose text becomes its "Notes" section."""
NOTES_HEADING, FIGURES_HEADING = "## Notes", "## Figures"
_NO_PAPER = {"e_pick": None, "e_place": None, "success_rate": None, "n_tasks": None}

# The paper's Table I and success rates (Deng et al. 2023, arXiv 2302.10445).
PAPER = {
    "graph_transporter": {
        "rope": {"e_pick": 0.045, "e_place": 0.031, "success_rate": 0.73, "n_tasks": 100},
        "ring": {"e_pick": 0.068, "e_place": 0.020, "success_rate": 0.68, "n_tasks": 100},
    },
    "baseline": {
        "rope": {"e_pick": 0.051, "e_place": 0.036, "success_rate": None, "n_tasks": None},
        "ring": {"e_pick": 0.085, "e_place": 0.038, "success_rate": None, "n_tasks": None},
    },
    # Not in the paper: the same model with the simulator's bead positions as keypoints, an upper
    # bound that separates the keypoint detector's share of the error from the rest.
    "ground_truth_keypoints": {"rope": dict(_NO_PAPER), "ring": dict(_NO_PAPER)},
}
# Nor are the rows of its trained model acting with fewer masks, test-time augmentation or any
# other inference setting.
_NO_ROW = {"rope": dict(_NO_PAPER), "ring": dict(_NO_PAPER)}
PAPER.update({key: _NO_ROW for key in MODELS if key not in PAPER})


def results_json(ours: dict) -> dict:
    """Keep exactly ``{model: {object: {e_pick, e_place, success_rate, n_tasks}}}`` (+ CI)."""
    out: dict = {}
    for model, per_object in ours.items():
        out[model] = {}
        for obj, r in per_object.items():
            entry = {
                "e_pick": r.get("e_pick"),
                "e_place": r.get("e_place"),
                "success_rate": r.get("success_rate"),
                "n_tasks": r.get("n_tasks"),
            }
            if r.get("n_tasks"):
                lo, hi = wilson_interval(int(r["successes"]), int(r["n_tasks"]))
                entry["success_ci95"] = [lo, hi]
                entry["mean_actions_successful"] = r.get("mean_actions_successful")
            if PAIRED_ERRORS in r:
                entry[PAIRED_ERRORS] = {
                    error: {
                        "difference": t["difference"],
                        "ci95": [t["ci95_low"], t["ci95_high"]],
                        "p_value": t["p_value"],
                        "n_frames": t["n_frames"],
                        "n_episodes": t["n_groups"],
                    }
                    for error, t in r[PAIRED_ERRORS].items()
                }
            out[model][obj] = entry
    return out


REFERENCE = "graph_transporter"
"""The row every other row is paired against, on the same tasks and on the same frames."""
PAIRED_ERRORS = f"imitation_vs_{REFERENCE}"
"""Key, in a row's object entry, of its imitation errors minus the reference's (``add_paired_errors``)."""


def add_paired_errors(ours: dict, frames: dict[str, dict | None], resamples: int = 10_000) -> None:
    """Put each row's paired imitation-error test against ``REFERENCE`` into ``ours``: ``frames``
    holds every row's ``imitation.frame_errors`` (None where its cache predates them, and then
    that row goes without)."""
    reference = frames.get(REFERENCE)
    if reference is None:
        return
    for key, mine in frames.items():
        if key == REFERENCE or mine is None:
            continue
        for obj, tests in paired_errors(mine, reference, resamples).items():
            ours[key].setdefault(obj, {})[PAIRED_ERRORS] = tests


def cell(x: float | None, pct: bool = False) -> str:
    """A table cell: an error to 3 decimals or a rate in whole percent; n/a where not measured."""
    if x is None:
        return "n/a"
    return f"{100 * x:.0f} %" if pct else f"{x:.3f}"


def results_markdown(ours: dict, context: dict) -> str:
    """The paper's numbers beside ours, with 95 % Wilson intervals, command, commit, machine."""
    res = results_json(ours)
    lines = [
        "# Results: Graph-Transporter reproduction",
        "",
        f"Command: `{context.get('command', '?')}`  ",
        f"Commit: `{context.get('commit', '?')}`  ",
        f"Machine: {context.get('machine', '?')}  ",
        f"Preset: {context.get('preset', '?')}; training steps {context.get('steps', '?')} at batch "
        f"{context.get('batch_size', '?')}; wall time {context.get('wall_time', '?')}",
    ]
    if context.get("train_options"):
        given = ", ".join(flag.removeprefix("--policy.") for flag in policy_flags(context["train_options"]))
        lines.append(f"Trained beyond the paper, every model alike: `{given}` (`--train-options`)  ")
    detector = context.get("detector")
    if detector:
        lines.append(
            f"Keypoint detector: pretrained alone for {detector['steps']} steps, then frozen; on the "
            f"val split {100 * detector['bead_coverage']:.0f} % of beads lie within one mask std of a "
            f"keypoint and {100 * detector['keypoint_precision']:.0f} % of keypoints on a bead."
        )
    lines += [
        "",
        "## Imitation error (the paper's Table I; lower is better, normalised by the image diagonal)",
        "",
        "| model | source | rope e_pick | rope e_place | ring e_pick | ring e_place |",
        "|---|---|---|---|---|---|",
    ]
    titles = {**MODEL_TITLES, **context.get("row_titles", {})}
    for model in row_order(res):
        p, title = PAPER.get(model, _NO_ROW), titles.get(model, model)
        lines.append(
            f"| {title} | paper | {cell(p['rope']['e_pick'])} | {cell(p['rope']['e_place'])} | "
            f"{cell(p['ring']['e_pick'])} | {cell(p['ring']['e_place'])} |"
        )
        o = res[model]
        lines.append(
            f"| {title} | ours | {cell(o.get('rope', {}).get('e_pick'))} | "
            f"{cell(o.get('rope', {}).get('e_place'))} | {cell(o.get('ring', {}).get('e_pick'))} | "
            f"{cell(o.get('ring', {}).get('e_place'))} |"
        )
    lines += [
        "",
        "## Success within 20 actions on held-out tasks (`lerobot-eval`)",
        "",
        "| model | object | paper | ours | 95 % CI | tasks | mean actions (successful) |",
        "|---|---|---|---|---|---|---|",
    ]
    for model in row_order(res):
        for obj in OBJECTS:
            o = res[model].get(obj)
            if not o or o.get("success_rate") is None:
                continue
            lo, hi = o["success_ci95"]
            mean_actions = o.get("mean_actions_successful")
            paper = cell(PAPER.get(model, _NO_ROW)[obj]["success_rate"], True)
            lines.append(
                f"| {titles.get(model, model)} | {obj} | {paper} | {cell(o['success_rate'], True)} | "
                f"{100 * lo:.0f}-{100 * hi:.0f} % | {o['n_tasks']} | "
                + (f"{mean_actions:.1f} |" if mean_actions is not None else "n/a |")
            )
    lines += _paired_error_lines(res, titles)
    lines += _paired_lines(ours, titles)
    lines += _success_shape_lines(ours, titles)
    lines += _shape_lines(ours, titles)
    notes = context.get("notes")
    if notes:
        lines += ["", NOTES_HEADING, "", notes]
    figures = context.get("figures") or []
    if figures:
        lines += ["", FIGURES_HEADING, ""] + [f"![{Path(f).stem}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def _paired_error_lines(res: dict, titles: dict[str, str]) -> list[str]:
    """Each other row's imitation errors against Graph-Transporter's on the same test frames."""
    rows = []
    for model in row_order(res):
        for obj in OBJECTS:
            tests = res[model].get(obj, {}).get(PAIRED_ERRORS)
            if not tests:
                continue
            cells = [
                f"{t['difference']:+.4f} ({t['ci95'][0]:+.4f} to {t['ci95'][1]:+.4f}) | {t['p_value']:.3f}"
                for t in (tests["e_pick"], tests["e_place"])
            ]
            rows.append(
                f"| {titles.get(model, model)} | {obj} | {' | '.join(cells)} | "
                f"{tests['e_pick']['n_frames']} / {tests['e_pick']['n_episodes']} |"
            )
    if not rows:
        return []
    reference = titles[REFERENCE]
    return [
        "",
        f"## Imitation error paired against {reference} (the same test frames)",
        "",
        f"Each row's error minus {reference}'s, frame by frame (positive: {reference} is closer to the "
        "oracle), with a 95 % bootstrap interval over episodes and a two-sided sign-flip p-value over "
        "episodes (the frames of one demonstration are not independent; small p: unlikely to be chance).",
        "",
        "| model | object | e_pick difference (95 % CI) | p | e_place difference (95 % CI) | p "
        "| frames / episodes |",
        "|---|---|---|---|---|---|---|",
        *rows,
    ]


def _paired_lines(ours: dict, titles: dict[str, str], reference: str = REFERENCE) -> list[str]:
    """Each other model against Graph-Transporter on the same held-out tasks, task by task."""
    rows = []
    for model in row_order(ours):
        if model == reference:
            continue
        for obj in OBJECTS:
            a = ours[model].get(obj, {}).get("episode_successes")
            b = ours.get(reference, {}).get(obj, {}).get("episode_successes")
            if not a or not b or len(a) != len(b):
                continue
            pair = paired_success(a, b)
            rows.append(
                f"| {titles.get(model, model)} | {obj} | {pair['only_a']} | {pair['only_b']} | "
                f"{pair['p_value']:.3f} |"
            )
    if not rows:
        return []
    return [
        "",
        f"## Paired against {titles[reference]} (the same held-out tasks)",
        "",
        "Tasks solved by only one of the two, and the two-sided exact McNemar p-value of that split "
        "(small: unlikely to be chance).",
        "",
        f"| model | object | solved only by it | solved only by {titles[reference]} | p |",
        "|---|---|---|---|---|",
        *rows,
    ]


def _success_shape_lines(ours: dict, titles: dict[str, str]) -> list[str]:
    """Each row's success on the held-out tasks of each goal shape (every row ran the same tasks)."""
    return _per_shape_tables(
        ours,
        titles,
        "success_by_shape",
        ("n_tasks", "tasks"),
        "Success per goal shape, {obj} (solved of the held-out tasks of each)",
        lambda part: f"{part['successes']} ({cell(part['success_rate'], pct=True)})",
    )


def _shape_lines(ours: dict, titles: dict[str, str]) -> list[str]:
    """Each row's imitation errors over the test frames of each goal shape: which goals a model
    misses, beside the success per row."""
    return _per_shape_tables(
        ours,
        titles,
        "by_shape",
        ("n_frames", "frames"),
        "Imitation error per goal shape, {obj} (e_pick / e_place on the test split's frames of each)",
        lambda part: f"{cell(part['e_pick'])} / {cell(part['e_place'])}",
    )


def _per_shape_tables(
    ours: dict, titles: dict[str, str], field: str, count: tuple[str, str], heading: str, show
) -> list[str]:
    """One table per object of each row's ``field`` (``{shape: part}``), shapes in the env's order
    as columns headed with the first row's ``count`` of each; ``show(part)`` is a cell."""
    from gym_deformable.tasks import goal_shapes_for

    key, unit = count
    lines: list[str] = []
    for obj in OBJECTS:
        measured = ((m, ours[m].get(obj, {}).get(field)) for m in row_order(ours))
        rows = [(m, by_shape) for m, by_shape in measured if by_shape]
        if not rows:
            continue
        counts: dict[str, int] = {}
        for _, by_shape in rows:
            for shape, part in by_shape.items():
                counts.setdefault(shape, part[key])
        shapes = [s for s in goal_shapes_for(obj == "ring") if s in counts]
        lines += [
            "",
            "## " + heading.format(obj=obj),
            "",
            "| model | "
            + " | ".join(f"{s} ({counts[s]} {unit[:-1] if counts[s] == 1 else unit})" for s in shapes)
            + " |",
            "|---|" + "---|" * len(shapes),
        ]
        for model, by_shape in rows:
            cells = [show(by_shape[s]) if s in by_shape else "n/a" for s in shapes]
            lines.append(f"| {titles.get(model, model)} | " + " | ".join(cells) + " |")
    return lines


def read_notes(results_dir: Path) -> str | None:
    """The hand-written analysis beside results.md (NOTES_FILE), or None when there is none."""
    path = results_dir / NOTES_FILE
    return path.read_text().strip() if path.is_file() else None


def replace_notes(markdown: str, notes: str) -> str:
    """results.md with its "Notes" section replaced, so hand-written analysis added after a run
    reaches the rendered file without rerunning (or keeping the outputs of) the reproduction."""
    body, found, figures = markdown.partition(f"\n\n{FIGURES_HEADING}\n")
    head = body.partition(f"\n\n{NOTES_HEADING}\n\n")[0].rstrip("\n")
    notes = notes.strip()
    return head + (f"\n\n{NOTES_HEADING}\n\n{notes}" if notes else "") + (found + figures if found else "\n")


def write_results(ours: dict, context: dict, results_dir: Path) -> tuple[Path, Path]:
    results_dir.mkdir(parents=True, exist_ok=True)
    json_path = results_dir / "results.json"
    md_path = results_dir / "results.md"
    write_text_atomically(json_path, json.dumps(results_json(ours), indent=2) + "\n")
    write_text_atomically(md_path, results_markdown(ours, context))
    return json_path, md_path
