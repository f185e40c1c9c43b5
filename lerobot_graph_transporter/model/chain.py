"""The object read as a chain: where a picked point of it should go on the goal.

Keypoints are an unordered set, so neither the place crop nor the paper's graph term says how
far along the rope a picked bead is, and on shapes with corners (the rope's L, V, N) that is
what decides its target. Here points on the object in each image (its pixels, spread by
``object_points``; or keypoints, or beads) are ordered into the shortest open path (rope) or
closed tour (ring), both chains are parametrised by arc length, the goal chain is read in the
direction (and, for a ring, from the start) that lies closest to the current one, the same
best-correspondence rule as the oracle's, and a pick point is carried from its position along
the current chain to the same position along the goal chain (``chain_place``); the same chains
give the oracle's whole rule (``chain_action``) and a model's input maps (``fraction_maps``).
A rope lying bunched has strokes closer than its points are spaced, and the shortest chain by
straight distances then zigzags between them; ``links="on_object"`` makes links that cross the
table cost more (``link_lengths``), so the chain follows the rope (docs/benchmarks.md section 3).
Where the beads are each in their own hue (the env's ``bead_colors="hue"``), ``links="hue"`` reads
a point's place along the object from its colour instead (``HueTransfer``): no chain to guess.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "CHAIN_LINKS",
    "ChainTransfer",
    "HueTransfer",
    "chain_action",
    "chain_order",
    "chain_place",
    "displacement_map",
    "fraction_maps",
    "hue_fractions",
    "image_transfer",
    "link_lengths",
    "object_mask",
    "object_pixels",
    "object_points",
    "resample_chain",
    "smooth_chain",
]

_SAMPLES = 64


def _path_length(dist: np.ndarray, order: np.ndarray, closed: bool) -> float:
    length = float(dist[order[:-1], order[1:]].sum())
    if closed:
        length += float(dist[order[-1], order[0]])
    return length


def _two_opt(dist: np.ndarray, order: list[int], closed: bool) -> list[int]:
    """Reverse stretches of the path while that shortens it (a local optimum)."""
    n = len(order)
    improved = True
    while improved:
        improved = False
        for i in range(1 if closed else 0, n - 1):
            for j in range(i + 1, n):
                before = dist[order[i - 1], order[i]] if (i > 0) else 0.0
                after_end = j + 1 if j + 1 < n else (0 if closed else None)
                after = dist[order[j], order[after_end]] if after_end is not None else 0.0
                new_before = dist[order[i - 1], order[j]] if (i > 0) else 0.0
                new_after = dist[order[i], order[after_end]] if after_end is not None else 0.0
                if new_before + new_after < before + after - 1e-12:
                    order[i : j + 1] = order[i : j + 1][::-1]
                    improved = True
    return order


OFF_OBJECT_PENALTY: float = 10.0
"""``link_lengths``: a link whose straight segment lies wholly off the object costs this many
times its length more."""


def link_lengths(points: np.ndarray, mask: np.ndarray | None = None, samples: int = 12) -> np.ndarray:
    """``(K, K)`` cost of joining each two of ``(K, 2)`` points in a chain: their distance, and,
    with ``mask`` (``(H, W)`` bool, the object's pixels, points in (row, col) pixel units), that
    distance times ``1 + OFF_OBJECT_PENALTY x`` the share of the segment between them that runs
    over the table. Consecutive points of a crumpled rope are joined along the rope; the
    shortest chain otherwise jumps across gaps between strokes that lie close."""
    points = np.asarray(points, dtype=np.float64)
    dist = np.linalg.norm(points[:, None] - points[None], axis=-1)
    if mask is None:
        return dist
    t = np.linspace(0.0, 1.0, samples)[:, None, None, None]
    along = points[None, :, None] + t * (points[None, None, :] - points[None, :, None])  # (S, K, K, 2)
    rows = np.clip(np.floor(along[..., 0]).astype(int), 0, mask.shape[0] - 1)
    cols = np.clip(np.floor(along[..., 1]).astype(int), 0, mask.shape[1] - 1)
    off = 1.0 - mask[rows, cols].mean(axis=0)
    return dist * (1.0 + OFF_OBJECT_PENALTY * off)


def chain_order(
    points: np.ndarray, closed: bool, starts: int | None = None, mask: np.ndarray | None = None
) -> np.ndarray:
    """Visiting order of ``(K, 2)`` points along a short open path (``closed=False``) or closed
    tour: the nearest-neighbour walk from every point (or from the first ``starts`` points only),
    each improved by 2-opt, the shortest kept; lengths are ``link_lengths`` (``mask`` there)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
        raise ValueError(f"points must be (K >= 2, 2), got {points.shape}")
    n = len(points)
    dist = link_lengths(points, mask)
    best, best_length = None, np.inf
    for start in range(n if starts is None else min(starts, n)):
        order, free = [start], np.ones(n, dtype=bool)
        free[start] = False
        for _ in range(n - 1):
            nxt = int(np.argmin(np.where(free, dist[order[-1]], np.inf)))
            order.append(nxt)
            free[nxt] = False
        candidate = np.array(_two_opt(dist, order, closed))
        length = _path_length(dist, candidate, closed)
        if length < best_length - 1e-12:
            best, best_length = candidate, length
    assert best is not None
    return best


def smooth_chain(chain: np.ndarray, closed: bool) -> np.ndarray:
    """One pass of the (1/4, 1/2, 1/4) filter along the chain (an open chain keeps its ends).

    Points spread over an object a few pixels wide zigzag across it, which lengthens the chain
    unevenly and skews arc-length positions; one pass removes most of that while rounding corners
    little (on rendered L, V and N goals one pass halved the worst transfer error, more passes
    raised it again)."""
    if closed:
        return 0.25 * np.roll(chain, 1, axis=0) + 0.5 * chain + 0.25 * np.roll(chain, -1, axis=0)
    out = chain.copy()
    out[1:-1] = 0.25 * chain[:-2] + 0.5 * chain[1:-1] + 0.25 * chain[2:]
    return out


def resample_chain(chain: np.ndarray, closed: bool, samples: int = _SAMPLES) -> np.ndarray:
    """``samples`` points evenly spaced in arc length along an ordered chain (a closed chain
    returns to its start but the start is not repeated)."""
    pts = np.concatenate([chain, chain[:1]]) if closed else chain
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1]
    if total <= 0:
        return np.repeat(chain[:1], samples, axis=0)
    s = np.linspace(0.0, total, samples, endpoint=not closed)
    return np.stack([np.interp(s, cum, pts[:, d]) for d in range(2)], axis=1)


def _project(chain: np.ndarray, closed: bool, point: np.ndarray) -> float:
    """Arc-length fraction in [0, 1) (closed) or [0, 1] (open) of the chain point nearest ``point``."""
    return float(_fractions(chain, closed, point[None])[0])


def _points_at(chain: np.ndarray, closed: bool, fractions: np.ndarray) -> np.ndarray:
    """``(N, 2)`` chain points at arc-length ``fractions`` (wrapped for a closed chain, clipped
    for an open one)."""
    pts = np.concatenate([chain, chain[:1]]) if closed else chain
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    fractions = np.asarray(fractions, dtype=np.float64)
    s = (fractions % 1.0 if closed else np.clip(fractions, 0.0, 1.0)) * cum[-1]
    return np.stack([np.interp(s, cum, pts[:, d]) for d in range(2)], axis=-1)


def _point_at(chain: np.ndarray, closed: bool, fraction: float) -> np.ndarray:
    return _points_at(chain, closed, np.array([fraction]))[0]


class ChainTransfer:
    """The current and goal points as aligned chains; ``__call__`` maps a current point to its
    goal position (same units as the points). ``smooth`` applies ``smooth_chain`` to both chains
    (for points spread over the object's pixels; exact bead or keypoint positions need none);
    ``starts`` is ``chain_order``'s, ``masks`` the current and goal images' object masks for
    ``link_lengths`` (None: straight distances)."""

    def __init__(
        self,
        current: np.ndarray,
        goal: np.ndarray,
        closed: bool,
        smooth: bool = False,
        starts: int | None = None,
        masks: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        current = np.asarray(current, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64)
        mask_current, mask_goal = masks if masks is not None else (None, None)
        self.closed = closed
        self.points = current  # as given, before ordering and smoothing
        self.current = current[chain_order(current, closed, starts, mask_current)]
        goal_chain = goal[chain_order(goal, closed, starts, mask_goal)]
        if smooth:
            self.current, goal_chain = smooth_chain(self.current, closed), smooth_chain(goal_chain, closed)
        c = resample_chain(self.current, closed)
        # Read the goal in the direction (and from the start, for a ring) closest to the current
        # chain under the sample-wise correspondence: the oracle's rule, on chains.
        best = np.inf
        for chain in (goal_chain, goal_chain[::-1]):
            g = resample_chain(chain, closed)
            for k in range(len(g)) if closed else [0]:
                error = float(np.linalg.norm(c - np.roll(g, -k, axis=0), axis=1).mean())
                if error < best - 1e-12:
                    best, self.goal, self.shift = error, chain, k / len(g)

    def fraction(self, point: np.ndarray) -> float:
        """Arc-length fraction of ``point``'s projection on the current chain."""
        return _project(self.current, self.closed, np.asarray(point, dtype=np.float64))

    def __call__(self, point: np.ndarray) -> np.ndarray:
        return _point_at(self.goal, self.closed, self.fraction(point) + self.shift)

    def place(self, pick_rc: np.ndarray) -> np.ndarray:
        """Place pixel (float row, col) of a pick pixel (integer row, col): its centre carried along."""
        return self(np.asarray(pick_rc, dtype=np.float64) + 0.5)

    def targets(self, points: np.ndarray) -> np.ndarray:
        """``__call__`` for each of ``(N, 2)`` points at once."""
        points = np.asarray(points, dtype=np.float64)
        return _points_at(self.goal, self.closed, _fractions(self.current, self.closed, points) + self.shift)


# An object pixel is a saturated one: the rope (red) and the ring (blue) against the grey table
# (channel spread 11 / 255). gym_deformable's colours; a scene with other colours needs its own.
SATURATION_THRESHOLD: float = 60 / 255


def object_mask(image: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool: the object's pixels of a ``(H, W, 3)`` RGB image in [0, 1]."""
    if image.ndim != 3 or image.shape[-1] != 3:
        raise ValueError(f"image must be (H, W, 3), got {image.shape}")
    return image.max(axis=-1) - image.min(axis=-1) > SATURATION_THRESHOLD


def object_pixels(image: np.ndarray) -> np.ndarray:
    """``(N, 2)`` integer (row, col) of the object's pixels of a ``(H, W, 3)`` RGB image in [0, 1]."""
    return np.argwhere(object_mask(image))


def _dilated(mask: np.ndarray) -> np.ndarray:
    """``mask`` grown by one pixel (8-neighbourhood): the edges of the rope, antialiased or
    shaded below the threshold, count as on it."""
    import torch
    import torch.nn.functional as F

    grown = F.max_pool2d(torch.from_numpy(mask.astype(np.float32))[None], 3, stride=1, padding=1)
    return grown[0].numpy() > 0


def object_points(image: np.ndarray, count: int, mask: np.ndarray | None = None) -> np.ndarray:
    """``count`` pixel centres ``(row, col)`` spread over the object's pixels of a ``(H, W, 3)``
    RGB image in [0, 1] by farthest-point sampling (from the top-most pixel, so deterministic);
    fewer if the object has fewer pixels. ``mask``: the image's ``object_mask``, if already made."""
    pixels = np.argwhere(object_mask(image) if mask is None else mask) + 0.5
    if len(pixels) <= count:
        return pixels
    chosen = [int(np.argmin(pixels[:, 0]))]
    nearest = np.linalg.norm(pixels - pixels[chosen[0]], axis=1)
    for _ in range(count - 1):
        chosen.append(int(np.argmax(nearest)))
        nearest = np.minimum(nearest, np.linalg.norm(pixels - pixels[chosen[-1]], axis=1))
    return pixels[chosen]


CHAIN_LINKS = ("straight", "on_object", "hue")
"""How an image's points are joined into a chain: by straight distances, by ``link_lengths``
over the object's mask (links across the table cost more), or by each point's own colour
(``HueTransfer``, for images of ``bead_colors="hue"`` beads, where no chain needs guessing)."""

MIN_HUE_SPREAD: float = 0.05
"""Below this standard deviation of the hue fractions over an image's object points, the beads are
one colour and ``links="hue"`` has nothing to read (a model trained on one-colour data)."""


def hue_fractions(image: np.ndarray, points: np.ndarray, closed: bool) -> np.ndarray:
    """Where along the object (0 to 1) each ``(row, col)`` point of a ``bead_colors="hue"`` image
    lies: its pixel's hue through the env's own inverse of its colouring (``hue_fraction``). Hue
    is kept under the scene's shading and the grey edges, so one pixel is enough."""
    from gym_deformable.objects import hue_fraction
    from matplotlib.colors import rgb_to_hsv

    rows, cols = np.clip(np.floor(points).astype(int), 0, np.array(image.shape[:2]) - 1).T
    return hue_fraction(rgb_to_hsv(np.clip(image[rows, cols], 0.0, 1.0))[:, 0], closed)


class HueTransfer:
    """``ChainTransfer``'s interface for images whose beads are each in their own hue: a point's
    place along the object is read from its colour, not from a chain through the points, so beads
    where strokes touch (the rope's N, a random ring's narrow tips) keep their identity.

    A target is the mean of the three goal-image points nearest in place along the object, under
    the reading of the goal (the rope either way round, the ring also turned along itself by any
    whole bead) whose targets lie closest to the current points: the env's best correspondence, as
    ``ChainTransfer`` takes it. The current image's ``points`` are ``count`` object points, the
    goal's twice as many, so a target falls between beads no more often than a pick does.
    ``masks``: the two images' ``object_mask``, if already made."""

    def __init__(
        self,
        current: np.ndarray,
        goal: np.ndarray,
        closed: bool,
        count: int,
        masks: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        self.closed = closed
        self.image, self.goal_image = current, goal
        mask_current, mask_goal = masks if masks is not None else (None, None)
        self.points = object_points(current, count, mask_current)
        self.goal_points = object_points(goal, 2 * count, mask_goal)
        if len(self.points) < 3 or len(self.goal_points) < 3:
            raise ValueError("HueTransfer needs at least 3 object pixels in each image")
        here = hue_fractions(current, self.points, closed)
        self.goal_fractions = hue_fractions(goal, self.goal_points, closed)
        if min(float(here.std()), float(self.goal_fractions.std())) < MIN_HUE_SPREAD:
            raise ValueError(
                "chain_links='hue' reads each bead's place along the object from its colour, but these "
                "images show the object in one colour; it needs data and envs with beads in their own "
                "hue (graph-transporter generate --bead-colors hue, lerobot-eval --env.bead_colors=hue)"
            )
        shifts = np.arange(count) / count if closed else np.zeros(1)
        best = np.inf
        for sign in (1.0, -1.0):
            for shift in shifts:
                error = float(np.linalg.norm(self._targets(here, sign, shift) - self.points, axis=1).mean())
                if error < best - 1e-12:
                    best, self.sign, self.shift = error, sign, float(shift)

    def _targets(self, fractions: np.ndarray, sign: float, shift: float) -> np.ndarray:
        if self.closed:
            wanted = (sign * fractions + shift) % 1.0
        else:
            wanted = fractions if sign > 0 else 1.0 - fractions
        apart = np.abs(self.goal_fractions[None] - wanted[:, None])
        if self.closed:
            apart = np.minimum(apart, 1.0 - apart)
        return self.goal_points[np.argsort(apart, axis=1, kind="stable")[:, :3]].mean(axis=1)

    def targets(self, points: np.ndarray) -> np.ndarray:
        """Goal position of each of ``(N, 2)`` current-image points, from their pixels' colours."""
        fractions = hue_fractions(self.image, np.asarray(points, dtype=np.float64), self.closed)
        return self._targets(fractions, self.sign, self.shift)

    def __call__(self, point: np.ndarray) -> np.ndarray:
        return self.targets(np.asarray(point, dtype=np.float64)[None])[0]

    def place(self, pick_rc: np.ndarray) -> np.ndarray:
        """Place pixel (float row, col) of a pick pixel (integer row, col), as ``ChainTransfer``'s."""
        return self(np.asarray(pick_rc, dtype=np.float64) + 0.5)

    def goal_fraction(self, points: np.ndarray) -> np.ndarray:
        """The goal image's ``(N, 2)`` points' places along the object, in the current image's
        reading (a current point and the goal point it belongs at share one)."""
        fractions = hue_fractions(self.goal_image, np.asarray(points, dtype=np.float64), self.closed)
        if self.closed:
            return (self.sign * (fractions - self.shift)) % 1.0
        return fractions if self.sign > 0 else 1.0 - fractions


def image_transfer(
    current: np.ndarray,
    goal: np.ndarray,
    closed: bool,
    count: int,
    starts: int | None = None,
    links: str = "straight",
) -> ChainTransfer | HueTransfer | None:
    """``ChainTransfer`` over the ``object_points`` of a current and a goal image (smoothed), in
    pixel (row, col) units, the points joined as ``links`` says (``CHAIN_LINKS``; ``"hue"``: a
    ``HueTransfer``, which raises ValueError on one-colour images), or None when either image
    shows fewer than 3 object pixels."""
    if links not in CHAIN_LINKS:
        raise ValueError(f"links must be one of {CHAIN_LINKS}, got {links!r}")
    mask_current, mask_goal = object_mask(current), object_mask(goal)
    if links == "hue":
        if mask_current.sum() < 3 or mask_goal.sum() < 3:
            return None
        return HueTransfer(current, goal, closed, count, (mask_current, mask_goal))
    points_current = object_points(current, count, mask_current)
    points_goal = object_points(goal, count, mask_goal)
    if len(points_current) < 3 or len(points_goal) < 3:
        return None
    masks = (_dilated(mask_current), _dilated(mask_goal)) if links == "on_object" else None
    return ChainTransfer(points_current, points_goal, closed, smooth=True, starts=starts, masks=masks)


def chain_place(
    current: np.ndarray,
    goal: np.ndarray,
    pick_rc: np.ndarray,
    closed: bool,
    count: int,
    links: str = "straight",
) -> np.ndarray | None:
    """Place pixel (float row, col) for a pick pixel's centre, carried along the object from the
    current to the goal image (``image_transfer``), or None when either image shows fewer than 3
    object pixels."""
    transfer = image_transfer(current, goal, closed, count, links=links)
    return None if transfer is None else transfer.place(pick_rc)


def chain_action(
    current: np.ndarray, goal: np.ndarray, closed: bool, count: int, links: str = "straight"
) -> tuple[np.ndarray, np.ndarray] | None:
    """The paper's oracle (Algorithm 1) on image chains instead of bead positions: of the
    current image's ``object_points``, pick the one whose chain target is farthest, and place
    it there. Pixel (row, col) floats, or None when either image shows fewer than 3 object
    pixels. No learning: the reference for what the geometry alone achieves."""
    transfer = image_transfer(current, goal, closed, count, links=links)
    if transfer is None:
        return None
    points = transfer.points
    targets = transfer.targets(points)
    k = int(np.argmax(np.linalg.norm(targets - points, axis=1)))
    return points[k], targets[k]


def displacement_map(
    current: np.ndarray,
    goal: np.ndarray,
    closed: bool,
    count: int,
    transfer: ChainTransfer | HueTransfer | None = None,
    links: str = "straight",
) -> np.ndarray | None:
    """``(H, W)`` map of how far (in pixels) each object pixel of the current image is from its
    chain target (``image_transfer``, or ``transfer`` when one is given), zero off the object: the
    oracle's pick criterion (the point farthest from where it belongs) for every pixel, to weight
    a learned pick map with. None when either image shows fewer than 3 object pixels."""
    transfer = transfer or image_transfer(current, goal, closed, count, links=links)
    if transfer is None:
        return None
    pixels = object_pixels(current)
    centres = pixels + 0.5
    out = np.zeros(current.shape[:2], dtype=np.float32)
    out[pixels[:, 0], pixels[:, 1]] = np.linalg.norm(transfer.targets(centres) - centres, axis=1)
    return out


def _fractions(chain: np.ndarray, closed: bool, points: np.ndarray) -> np.ndarray:
    """Arc-length fraction of each of ``points``' projections on the chain (vectorised)."""
    pts = np.concatenate([chain, chain[:1]]) if closed else chain
    a, ab = pts[:-1], np.diff(pts, axis=0)
    seg = np.linalg.norm(ab, axis=1)
    total = max(float(seg.sum()), 1e-12)
    start = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    t = ((points[:, None] - a[None]) * ab[None]).sum(-1) / np.maximum((ab**2).sum(-1), 1e-18)[None]
    t = np.clip(t, 0.0, 1.0)
    dist = np.linalg.norm(a[None] + t[..., None] * ab[None] - points[:, None], axis=-1)
    k = dist.argmin(axis=1)
    return (start[k] + t[np.arange(len(points)), k] * seg[k]) / total


FRACTION_CHANNELS: int = 4
"""``fraction_maps`` channels: cos and sin of the phase, for the current and the goal image."""


def fraction_maps(
    current: np.ndarray, goal: np.ndarray, closed: bool, count: int, links: str = "straight"
) -> np.ndarray:
    """``(4, H, W)`` maps of how far along the object each object pixel is, for a model's input.

    Channels: cos and sin of the phase at each current-image object pixel, then the same for the
    goal image, zero off the object; the phase is pi x the arc-length fraction for a rope (its two
    ends apart) and 2 pi x it for a ring (no end). The goal chain is read in the direction and
    from the start that ``ChainTransfer`` aligns to the current one, so a current pixel and the
    goal pixel it belongs at carry the same phase: a place kernel cropped from these channels
    correlates highest where the phases agree. All zero when an image shows fewer than 3 object
    pixels."""
    height, width = current.shape[:2]
    maps = np.zeros((FRACTION_CHANNELS, height, width), dtype=np.float32)
    # The first points of a farthest-point sample are the object's extremes, so walks from 8 of
    # them order it as well as from all and keep this cheap enough to run on every training sample.
    transfer = image_transfer(current, goal, closed, count, starts=8, links=links)
    if transfer is None:
        return maps
    scale = 2 * np.pi if closed else np.pi
    for channel, image in ((0, current), (2, goal)):
        pixels = object_pixels(image)
        if isinstance(transfer, HueTransfer):
            centres = pixels + 0.5
            fraction = transfer.goal_fraction(centres) if channel else hue_fractions(image, centres, closed)
        else:
            chain, shift = (transfer.goal, -transfer.shift) if channel else (transfer.current, 0.0)
            fraction = _fractions(chain, closed, pixels + 0.5)
            fraction = (fraction + shift) % 1.0 if closed else fraction
        phase = scale * fraction
        maps[channel, pixels[:, 0], pixels[:, 1]] = np.cos(phase)
        maps[channel + 1, pixels[:, 0], pixels[:, 1]] = np.sin(phase)
    return maps
