"""The paper's metrics: imitation error (its equations 1 and 2), success-rate intervals, and
comparisons of two models' successes (paired on the same held-out tasks, or unpaired) and of their
imitation errors (paired on the same frames)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def imitation_error(predicted_rc: np.ndarray, oracle_rc: np.ndarray, height: int, width: int) -> np.ndarray:
    """Pixel distance between predicted and oracle points over the image diagonal, per sample.

    ``e = ||p - o|| / sqrt(w^2 + h^2)``; inputs are ``(N, 2)`` pixel coordinates.
    """
    predicted_rc = np.asarray(predicted_rc, dtype=np.float64)
    oracle_rc = np.asarray(oracle_rc, dtype=np.float64)
    if predicted_rc.shape != oracle_rc.shape or predicted_rc.shape[-1] != 2:
        raise ValueError(f"expected two (N, 2) arrays, got {predicted_rc.shape} and {oracle_rc.shape}")
    return np.linalg.norm(predicted_rc - oracle_rc, axis=-1) / math.hypot(height, width)


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval for a binomial proportion (sensible at 0 % and 100 %)."""
    if n <= 0:
        raise ValueError("n must be positive")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must lie in [0, {n}], got {successes}")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def mcnemar_exact_p(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar test on the tasks exactly one of two models solved.

    Every model meets the same held-out tasks, so the comparison is paired: the tasks both or
    neither solved say nothing about which is better, and overlapping Wilson intervals can hide
    a split of the others that chance would rarely produce. Returns the probability of a split at
    least this uneven if both were equally good (binomial, p = 1/2).
    """
    if only_a < 0 or only_b < 0:
        raise ValueError(f"counts must be >= 0, got {only_a} and {only_b}")
    n = only_a + only_b
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(only_a, only_b) + 1))
    return min(1.0, 2 * tail / 2**n)


def fisher_exact_p(successes_a: int, n_a: int, successes_b: int, n_b: int) -> float:
    """Two-sided exact Fisher test of two success rates measured on different tasks or runs.

    For comparisons that cannot be paired task by task (pooled seeds of one model against another
    model's runs): the probability, given the total number of successes, of a split between the
    two at most as likely as the one observed (hypergeometric).
    """
    if n_a <= 0 or n_b <= 0 or not 0 <= successes_a <= n_a or not 0 <= successes_b <= n_b:
        raise ValueError(f"need 0 <= successes <= n > 0, got {successes_a}/{n_a} and {successes_b}/{n_b}")
    total = successes_a + successes_b

    def prob(k: int) -> float:
        return math.comb(n_a, k) * math.comb(n_b, total - k) / math.comb(n_a + n_b, total)

    observed = prob(successes_a)
    support = range(max(0, total - n_b), min(n_a, total) + 1)
    return min(1.0, sum(q for k in support if (q := prob(k)) <= observed * (1 + 1e-9)))


def paired_success(a: Sequence[bool], b: Sequence[bool]) -> dict[str, float]:
    """Per-task successes of two models on the same tasks: counts and the McNemar p-value."""
    if len(a) != len(b) or not len(a):
        raise ValueError(f"need two equally long, non-empty success lists, got {len(a)} and {len(b)}")
    only_a = sum(1 for x, y in zip(a, b, strict=True) if x and not y)
    only_b = sum(1 for x, y in zip(a, b, strict=True) if y and not x)
    both = sum(1 for x, y in zip(a, b, strict=True) if x and y)
    return {
        "n_tasks": len(a),
        "a_successes": only_a + both,
        "b_successes": only_b + both,
        "both": both,
        "only_a": only_a,
        "only_b": only_b,
        "p_value": mcnemar_exact_p(only_a, only_b),
    }


def paired_error_difference(
    a: Sequence[float],
    b: Sequence[float],
    groups: Sequence[int],
    resamples: int = 10_000,
    seed: int = 0,
) -> dict[str, float]:
    """Mean of ``a`` minus mean of ``b`` over the same frames, with a 95 % interval and a
    two-sided p-value that treat each group (an episode) as one unit.

    Why by episode: the frames of one demonstration share its object and goal, so a frame-level
    test would count one hard episode many times. The interval is a bootstrap over episodes; the
    p-value flips the sign of each episode's summed difference at random (under "no difference"
    either model's errors could be the other's)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    groups = np.asarray(groups)
    if not (a.ndim == 1 and a.shape == b.shape == groups.shape):
        raise ValueError(f"expected three 1-D sequences of one length: {a.shape} {b.shape} {groups.shape}")
    if resamples < 1:
        raise ValueError(f"resamples must be >= 1, got {resamples}")
    labels, index = np.unique(groups, return_inverse=True)
    n_groups = len(labels)
    if n_groups < 2:
        raise ValueError(f"need frames from at least two groups (episodes), got {n_groups}")
    sums = np.bincount(index, weights=a - b, minlength=n_groups)
    counts = np.bincount(index, minlength=n_groups).astype(np.float64)
    observed = sums.sum() / counts.sum()
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, n_groups, size=(resamples, n_groups))
    boot = sums[picks].sum(axis=1) / counts[picks].sum(axis=1)
    signs = rng.choice((-1.0, 1.0), size=(resamples, n_groups))
    flipped = np.abs((signs * sums).sum(axis=1) / counts.sum())
    low, high = np.quantile(boot, [0.025, 0.975])
    return {
        "mean_a": float(a.mean()),
        "mean_b": float(b.mean()),
        "difference": float(observed),
        "ci95_low": float(low),
        "ci95_high": float(high),
        "p_value": float((np.sum(flipped >= abs(observed) - 1e-15) + 1) / (resamples + 1)),
        "n_frames": len(a),
        "n_groups": n_groups,
    }


def paired_errors(
    run: dict[str, dict[str, list]],
    reference: dict[str, dict[str, list]],
    resamples: int = 10_000,
    seed: int = 0,
) -> dict[str, dict[str, dict]]:
    """``{object: {"e_pick"|"e_place": paired_error_difference}}``: ``run``'s errors minus
    ``reference``'s, both ``imitation.frame_errors``' output, tested by episode. Errors measured on
    other frames (another split or dataset) are an error; an object that one of them lacks, or
    whose frames come from a single episode (nothing to test by episode), is left out."""
    out = {}
    for obj, ref in reference.items():
        mine = run.get(obj)
        if mine is None or len(set(ref["episode"])) < 2:
            continue
        if mine["episode"] != ref["episode"]:
            raise ValueError(f"the two runs' errors of {obj} were measured on other frames")
        out[obj] = {
            f"e_{error}": paired_error_difference(mine[error], ref[error], ref["episode"], resamples, seed)
            for error in ("pick", "place")
        }
    return out


def keypoint_coverage(keypoints_rc: np.ndarray, beads_rc: np.ndarray, radius: float) -> tuple[float, float]:
    """How well keypoints sit on the object: (bead coverage, keypoint precision) in [0, 1].

    Bead coverage is the share of beads within ``radius`` pixels of some keypoint (does the mask
    reveal the whole object?); precision is the share of keypoints within ``radius`` of some bead
    (do keypoints land on the object at all?). Inputs are ``(K, 2)`` and ``(N, 2)`` pixels.
    """
    keypoints_rc = np.asarray(keypoints_rc, dtype=np.float64)
    beads_rc = np.asarray(beads_rc, dtype=np.float64)
    if keypoints_rc.ndim != 2 or beads_rc.ndim != 2 or keypoints_rc.shape[1] != 2 or beads_rc.shape[1] != 2:
        raise ValueError(f"expected (K, 2) and (N, 2) arrays, got {keypoints_rc.shape} and {beads_rc.shape}")
    if not len(keypoints_rc) or not len(beads_rc):
        raise ValueError("need at least one keypoint and one bead")
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius}")
    dist = np.linalg.norm(beads_rc[:, None, :] - keypoints_rc[None, :, :], axis=-1)
    return float((dist.min(axis=1) <= radius).mean()), float((dist.min(axis=0) <= radius).mean())
