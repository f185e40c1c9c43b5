"""The task plan: which object, split and seed every task of a generation run gets.

A plan is a pure function of its arguments, so a resumed or sharded run sees exactly the same
tasks, and each task's seed depends only on (seed, task index), not on worker scheduling.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
from gym_deformable.env import TASK_DESCRIPTIONS
from gym_deformable.objects import check_bead_colors
from gym_deformable.tasks import goal_shapes_for

from lerobot_graph_transporter.demonstrations.dagger import Behaviour
from lerobot_graph_transporter.inference_overrides import InferenceOverrides

OBJECTS = ("rope", "ring")
SPLITS = ("train", "val", "test")
TASK_TEXT = TASK_DESCRIPTIONS  # the same words the env reports, so train and eval agree


@dataclass(frozen=True)
class TaskSpec:
    index: int
    object: str
    split: str
    seed: int
    goal_shapes: tuple[str, ...] | None = None
    bead_colors: str = "uniform"


@dataclass(frozen=True)
class GenerationPlan:
    """Everything that decides a dataset's content; stored beside it to detect mismatches.

    With ``behaviour_policy`` (a checkpoint) the episodes are that policy's own rollouts, each
    visited state labelled with the oracle's action (DAgger's data aggregation): the states a
    trained policy reaches after its own mistakes, which oracle demonstrations never show.
    ``oracle_share`` is the chance that a step executes the oracle's action instead (DAgger's
    beta); ``inference_masks`` ... ``chain_links`` (one field per ``InferenceOverrides`` setting)
    replace the checkpoint's settings while it acts. ``goal_shapes`` draws every task's goal from
    those shapes only (each object from the listed shapes it has, e.g. N for the rope; None: the
    paper's mix), for data aimed at one kind of goal. ``bead_colors="hue"`` renders every bead in
    its own hue (the env's make kwarg): the same tasks, physics and oracle actions as the paper's
    one-colour object, only the images say which bead lies where."""

    tasks_per_object: int = 500
    objects: tuple[str, ...] = OBJECTS
    seed: int = 0
    val_fraction: float = 0.1
    test_fraction: float = 0.1
    max_actions: int = 20
    behaviour_policy: str | None = None
    inference_masks: str | None = None
    oracle_share: float = 0.0
    test_time_augmentation: str | None = None
    place_source: str | None = None
    pick_prior: str | None = None
    chain_links: str | None = None
    goal_shapes: tuple[str, ...] | None = None
    bead_colors: str = "uniform"

    def __post_init__(self) -> None:
        if self.tasks_per_object < 1:
            raise ValueError(f"--tasks-per-object must be >= 1, got {self.tasks_per_object}")
        if not self.objects:
            raise ValueError("--objects must name at least one of rope, ring")
        for obj in self.objects:
            if obj not in OBJECTS:
                raise ValueError(f"unknown object {obj!r}; choose from {OBJECTS}")
        if len(set(self.objects)) != len(self.objects):
            raise ValueError(f"--objects lists an object twice: {self.objects}")
        fractions = (self.val_fraction, self.test_fraction)
        if any(f < 0 for f in fractions) or sum(fractions) >= 1:
            raise ValueError("val and test fractions must be >= 0 and sum to less than 1")
        if self.max_actions < 1:
            raise ValueError(f"max_actions must be >= 1, got {self.max_actions}")
        if not 0.0 <= self.oracle_share <= 1.0:
            raise ValueError(f"--oracle-share must be in [0, 1], got {self.oracle_share}")
        check_bead_colors(self.bead_colors, "--bead-colors")
        if self.goal_shapes is not None:
            by_object = goal_shapes_by_object(self.goal_shapes, self.objects)  # checks the names
            # one spelling per set, so a resumed run given the shapes in another order is the same plan
            object.__setattr__(self, "goal_shapes", goal_shapes_spelling(by_object))
        overrides = self.overrides  # checks the values
        if self.behaviour_policy is None and (overrides.given() or self.oracle_share):
            flags = ", ".join(f"--policy.{name}" for name in asdict(overrides))
            raise ValueError(f"{flags} and --oracle-share need --policy.path")

    def shapes_for(self, obj: str) -> tuple[str, ...] | None:
        """The goal shapes of ``obj``'s tasks (None: all of them, the paper's mix)."""
        if self.goal_shapes is None:
            return None
        return goal_shapes_by_object(self.goal_shapes, self.objects)[obj]

    @property
    def overrides(self) -> InferenceOverrides:
        """The behaviour policy's inference settings (flat fields above, so plan.json stays flat)."""
        return InferenceOverrides(**{f.name: getattr(self, f.name) for f in fields(InferenceOverrides)})

    def behaviour(self) -> Behaviour | None:
        if self.behaviour_policy is None:
            return None
        return Behaviour(self.behaviour_policy, self.oracle_share, self.overrides)

    @property
    def n_tasks(self) -> int:
        return self.tasks_per_object * len(self.objects)

    def split_sizes(self) -> dict[str, int]:
        """Per-object split sizes: 400/50/50 for the paper's 500 tasks per object."""
        n = self.tasks_per_object
        n_val = round(self.val_fraction * n)
        n_test = round(self.test_fraction * n)
        if n >= 3:  # a tiny run still gets one held-out task of each kind
            n_val = max(n_val, 1) if self.val_fraction > 0 else 0
            n_test = max(n_test, 1) if self.test_fraction > 0 else 0
        return {"train": n - n_val - n_test, "val": n_val, "test": n_test}

    def tasks(self) -> list[TaskSpec]:
        """Tasks ordered train, val, test; objects interleaved inside each split."""
        sizes = self.split_sizes()
        shapes = {obj: self.shapes_for(obj) for obj in self.objects}
        out: list[TaskSpec] = []
        for split in SPLITS:
            for _ in range(sizes[split]):
                for obj in self.objects:
                    index = len(out)
                    seed = task_seed(self.seed, index)
                    out.append(TaskSpec(index, obj, split, seed, shapes[obj], self.bead_colors))
        return out

    def to_json(self) -> dict:
        d = asdict(self)
        d["objects"] = list(self.objects)
        if self.goal_shapes is None:
            del d["goal_shapes"]  # plan.json of a default run stays as it was, so it still resumes
        else:
            d["goal_shapes"] = list(self.goal_shapes)
        if self.bead_colors == "uniform":
            del d["bead_colors"]  # likewise: plans written before marked beads resume unchanged
        return d

    @classmethod
    def from_json(cls, d: dict) -> GenerationPlan:
        """Also reads plans written before the DAgger fields existed (they take their defaults)."""
        d = dict(d)
        d["objects"] = tuple(d["objects"])
        if d.get("goal_shapes") is not None:
            d["goal_shapes"] = tuple(d["goal_shapes"])
        return cls(**d)

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_json(), indent=2))

    @classmethod
    def load(cls, path: Path) -> GenerationPlan:
        return cls.from_json(json.loads(path.read_text()))


def goal_shapes_by_object(shapes: Sequence[str], objects: Sequence[str]) -> dict[str, tuple[str, ...]]:
    """Each object's share of ``--goal-shapes`` (the listed shapes it has, in its own order).
    Every shape must belong to one of the objects and every object must get one, so that a typo
    or a forgotten ``--objects`` is an error, not a silently smaller mix."""
    if not shapes:
        raise ValueError("--goal-shapes must name at least one shape")
    own = {obj: goal_shapes_for(obj == "ring") for obj in objects}
    stray = [s for s in shapes if not any(s in o for o in own.values())]
    if stray:
        raise ValueError(f"--goal-shapes {stray} belong to none of {tuple(objects)}; their shapes: {own}")
    out = {}
    for obj, theirs in own.items():
        mine = [s for s in shapes if s in theirs]
        if not mine:
            raise ValueError(
                f"--goal-shapes {list(shapes)} has none of the {obj}'s shapes {theirs}; "
                f"name one, or leave the {obj} out with --objects"
            )
        out[obj] = goal_shapes_for(obj == "ring", mine)
    return out


def goal_shapes_spelling(by_object: dict[str, tuple[str, ...]]) -> tuple[str, ...]:
    """One spelling of a ``goal_shapes_by_object`` split: each shape once, objects in turn, each
    object's shapes in its own order (a plan's field, ``evaluate``'s folder names)."""
    return tuple(dict.fromkeys(s for shapes in by_object.values() for s in shapes))


def task_seed(seed: int, index: int) -> int:
    """A 31-bit seed from an independent stream per task (not seed + index, which would
    collide with small integer seeds such as lerobot-eval's)."""
    return int(np.random.SeedSequence([seed, index, 0x6A7]).generate_state(1)[0] & 0x7FFFFFFF)


def parse_range(text: str | None, n: int) -> range:
    """``"a:b"`` -> range(a, b) over task indices, for sharding a plan across machines."""
    if not text:
        return range(n)
    try:
        start_s, end_s = text.split(":")
        start = int(start_s) if start_s else 0
        end = int(end_s) if end_s else n
    except ValueError as e:
        raise ValueError(f"--task-range must look like START:END, got {text!r}") from e
    if not 0 <= start < end <= n:
        raise ValueError(f"--task-range {text!r} must satisfy 0 <= START < END <= {n}")
    return range(start, end)
