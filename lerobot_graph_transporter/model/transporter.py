"""Graph-Transporter head: masked pick map, graph-shifted query crop correlated with a key map.

Crop and correlation share one centre convention so that correlating a crop of a map with the
map peaks at the crop centre: a crop of size ``k`` around pixel ``(r, c)`` covers rows
``r - k // 2 .. r - k // 2 + k - 1`` (and the same for columns), for odd and even ``k`` alike.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .fcn import FCN
from .graph import GraphEncoder
from .keypoints import gaussian_mask, pixels_to_keypoints
from .symmetry import (
    SYMMETRIES,
    Symmetry,
    invert_images,
    transform_images,
    transform_pixels,
    transform_points,
)

__all__ = [
    "GraphTransporterNet",
    "argmax_rc",
    "crop_around",
    "cross_correlate",
    "pixel_cross_entropy",
]


def _pads(size: int) -> tuple[int, int]:
    """(before, after) zero padding so that a size-``size`` window is centred at ``size // 2``."""
    return size // 2, size - 1 - size // 2


def _check_rc(rc: Tensor, height: int, width: int, name: str) -> None:
    if rc.dim() != 2 or rc.shape[1] != 2:
        raise ValueError(f"{name} must be (B, 2) (row, col), got {tuple(rc.shape)}")
    if rc.dtype.is_floating_point:
        raise TypeError(f"{name} must be an integer tensor, got {rc.dtype}")
    if ((rc[:, 0] < 0) | (rc[:, 0] >= height) | (rc[:, 1] < 0) | (rc[:, 1] >= width)).any():
        raise ValueError(f"{name} has pixels outside the {height}x{width} image")


def crop_around(feature: Tensor, centers_rc: Tensor, size: int) -> Tensor:
    """(B, C, H, W), (B, 2) long pixel (row, col) -> (B, C, size, size), zero beyond the border.

    Exact gather (no interpolation), differentiable with respect to ``feature``.
    """
    b, _, h, w = feature.shape
    _check_rc(centers_rc, h, w, "centers_rc")
    before, after = _pads(size)
    padded = F.pad(feature, (before, after, before, after))
    # In the padded map the window of centre (r, c) starts at (r, c).
    offs = torch.arange(size, device=feature.device)
    rows = centers_rc[:, 0:1].long() + offs  # (B, size)
    cols = centers_rc[:, 1:2].long() + offs
    batch = torch.arange(b, device=feature.device).view(b, 1, 1)
    patch = padded[batch, :, rows[:, :, None], cols[:, None, :]]  # (B, size, size, C)
    return patch.permute(0, 3, 1, 2)


def _smooth_length(n: int) -> int:
    """Smallest 2-3-5-smooth integer >= n (FFT sizes that factor into small primes are fast)."""
    while True:
        m = n
        for p in (2, 3, 5):
            while m % p == 0:
                m //= p
        if m == 1:
            return n
        n += 1


def cross_correlate(key: Tensor, kernel: Tensor, method: str = "fft") -> Tensor:
    """Per-sample cross-correlation, same size: (B, C, H, W), (B, C, k, k) -> (B, H, W).

    ``out[b, p] = sum(kernel[b] * crop_around(key[b], p, k)) / k**2`` (the authors' 1/k^2
    scaling). ``method="fft"`` (default) multiplies zero-padded spectra, which on a 2-core CPU is
    about 100x faster than ``method="conv"`` for a 64 px kernel on a 128 px map (a grouped
    convolution with the batch folded into the groups; kept as the direct reference). Half
    precision inputs are correlated in float32 by the FFT path.
    """
    b, c, h, w = key.shape
    kb, kc, kh, kw = kernel.shape
    if (kb, kc) != (b, c) or kh != kw:
        raise ValueError(f"kernel {tuple(kernel.shape)} does not match key {tuple(key.shape)}")
    before, after = _pads(kh)
    if method == "conv":
        padded = F.pad(key, (before, after, before, after))
        padded = padded.reshape(1, b * c, h + kh - 1, w + kw - 1)
        out = F.conv2d(padded, kernel, groups=b)  # weight (B, C, k, k): one output per sample
        return out.view(b, h, w) / (kh * kw)
    if method != "fft":
        raise ValueError(f"unknown method {method!r}; use 'fft' or 'conv'")
    # Circular correlation of zero-padded signals: corr[d] = sum_x kernel[x] key[x + d]. With
    # an FFT length >= H + k - 1 nothing aliases, and out[p] = corr[p - k // 2] (mod length).
    fh, fw = _smooth_length(h + kh - 1), _smooth_length(w + kw - 1)
    dtype = torch.promote_types(key.dtype, torch.float32)
    spec = torch.fft.rfft2(key.to(dtype), s=(fh, fw)) * torch.fft.rfft2(kernel.to(dtype), s=(fh, fw)).conj()
    corr = torch.fft.irfft2(spec.sum(dim=1), s=(fh, fw))
    rows = (torch.arange(h, device=key.device) - before) % fh
    cols = (torch.arange(w, device=key.device) - before) % fw
    return corr[:, rows][:, :, cols] / (kh * kw)


def pixel_cross_entropy(logits: Tensor, target_rc: Tensor) -> Tensor:
    """Softmax cross-entropy over all pixels of (B, H, W) logits against one target pixel each."""
    b, h, w = logits.shape
    _check_rc(target_rc, h, w, "target_rc")
    index = target_rc[:, 0].long() * w + target_rc[:, 1].long()
    return F.cross_entropy(logits.reshape(b, h * w), index)


def argmax_rc(logits: Tensor) -> Tensor:
    """(B, H, W) -> (B, 2) long pixel (row, col) of the maximum (first one on ties)."""
    b, h, w = logits.shape
    flat = logits.reshape(b, h * w).argmax(dim=1)
    return torch.stack([flat // w, flat % w], dim=1)


def _weighted(scores: Tensor, weight: Tensor | None, log: bool) -> Tensor:
    """``scores`` (B, H, W: logits if ``log``, else probabilities) times ``weight``, per sample
    whose weights are not all zero."""
    if weight is None:
        return scores
    if weight.shape != scores.shape:
        raise ValueError(f"pick_weight must be {tuple(scores.shape)}, got {tuple(weight.shape)}")
    if (weight < 0).any() or not torch.isfinite(weight).all():
        raise ValueError("pick_weight must be finite and >= 0")
    weight = weight.to(scores)
    usable = weight.flatten(1).amax(1) > 0
    weight = torch.where(usable[:, None, None], weight, torch.ones_like(weight))
    return scores + weight.log() if log else scores * weight


class GraphTransporterNet(nn.Module):
    """Pick and place heat maps from the current and goal images and their keypoints.

    pick  = pick_fcn([I_t, I_g]) * M_t
    place = (key_fcn([I_t, I_g]) star K_s) * M_g,  K_s = crop(query_fcn([I_t, I_g]), pick)
                                                        + K_g - K_t
    With ``use_graph=False`` this is the paper's "Transporter without graph" baseline: no masks,
    no graph offsets, keypoints ignored. ``pick_relative_graph=True`` (not in the paper) also
    gives every vertex of both graphs its offset from the pick point, so that K_g - K_t can
    depend on which part of the object is picked; in the paper it is the same for every pick.
    ``use_masks=False`` (not in the paper, an ablation) keeps the graph offsets and drops M_t and
    M_g; ``use_offset=False`` (the other half of that ablation) keeps the masks and drops the
    graph offset K_g - K_t, with no graph encoders at all. Together they tell which of the two
    parts of the graph model moves its results. ``shared_encoder=True`` (not in the paper) encodes
    both graphs with one encoder (``encoder_t``; ``encoder_g`` is None), so K_g - K_t vanishes
    when the two graphs are equal and has no part common to every frame. ``extra_channels``
    (not in the paper) are maps stacked onto the two images at the FCNs' input (the policy's
    ``chain_channels``: how far along the object each pixel is, ``model.chain.fraction_maps``).
    """

    def __init__(
        self,
        num_keypoints: int = 16,
        crop_size: int = 64,
        fcn_width: int = 32,
        fcn_depth: int = 3,
        kernel_channels: int = 3,
        gcn_hidden: int = 64,
        mask_inv_std: float = 10.0,
        use_graph: bool = True,
        image_channels: int = 3,
        knn: int = 2,
        pick_relative_graph: bool = False,
        use_masks: bool = True,
        use_offset: bool = True,
        shared_encoder: bool = False,
        extra_channels: int = 0,
    ) -> None:
        super().__init__()
        self.extra_channels = extra_channels
        self.num_keypoints = num_keypoints
        self.pick_relative_graph = pick_relative_graph
        self.use_masks = use_masks and use_graph  # the baseline has no keypoints to mask with
        self.use_offset = use_offset and use_graph
        self.shared_encoder = shared_encoder and self.use_offset
        self.crop_size = crop_size
        self.mask_inv_std = mask_inv_std
        self.use_graph = use_graph
        in_ch = 2 * image_channels + extra_channels
        self.pick_fcn = FCN(in_ch, 1, fcn_width, fcn_depth)
        self.query_fcn = FCN(in_ch, kernel_channels, fcn_width, fcn_depth)
        self.key_fcn = FCN(in_ch, kernel_channels, fcn_width, fcn_depth)
        if self.use_offset:
            vertex = 4 if pick_relative_graph else 2  # (x, y) [+ offset from the pick]
            shape = (num_keypoints, gcn_hidden, kernel_channels, crop_size, knn, vertex)
            self.encoder_t = GraphEncoder(*shape)
            self.encoder_g = None if self.shared_encoder else GraphEncoder(*shape)
        else:
            self.encoder_t = None
            self.encoder_g = None

    # -- pieces, public so a policy or a test can use them one at a time -------------------
    def feature_maps(
        self, current: Tensor, goal: Tensor, extra: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Raw (B, H, W) pick map and (B, C, H, W) query and key maps of the stacked images (and
        the ``extra_channels`` maps, (B, E, H, W), when the net has them)."""
        if current.shape != goal.shape:
            raise ValueError(f"current {tuple(current.shape)} and goal {tuple(goal.shape)} differ")
        given = 0 if extra is None else extra.shape[1]
        if given != self.extra_channels or (extra is not None and extra.shape[2:] != current.shape[2:]):
            raise ValueError(
                f"this net takes {self.extra_channels} extra input maps of the images' size, got "
                f"{'none' if extra is None else tuple(extra.shape)}"
            )
        x = torch.cat([current, goal] + ([] if extra is None else [extra.to(current.dtype)]), dim=1)
        return self.pick_fcn(x)[:, 0], self.query_fcn(x), self.key_fcn(x)

    def _require(self, kp: Tensor | None, name: str) -> Tensor:
        if kp is None:
            raise ValueError(f"{name} is required when use_graph=True")
        if kp.dim() != 3 or kp.shape[1:] != (self.num_keypoints, 2):
            raise ValueError(f"{name} must be (B, {self.num_keypoints}, 2), got {tuple(kp.shape)}")
        return kp

    def mask(self, keypoints: Tensor, height: int, width: int) -> Tensor:
        """(B, K, 2) keypoints -> (B, H, W) Gaussian mask (M_t or M_g)."""
        return gaussian_mask(keypoints, height, width, self.mask_inv_std)

    def pick_logits(self, pick_map: Tensor, kp_current: Tensor | None, masked: bool = True) -> Tensor:
        """Mask the raw pick map with M_t (graph model) or pass it through (baseline, no masks;
        or ``masked=False``, the trained mask left out at inference)."""
        if not (self.use_masks and masked):
            return pick_map
        kp_current = self._require(kp_current, "kp_current")
        return pick_map * self.mask(kp_current, *pick_map.shape[-2:])

    def place_kernel(
        self, query: Tensor, pick_rc: Tensor, kp_current: Tensor | None, kp_goal: Tensor | None
    ) -> Tensor:
        """K_s = crop(query, pick) + K_g - K_t (graph model) or the plain crop (baseline, no offset)."""
        kernel = crop_around(query, pick_rc, self.crop_size)
        if not self.use_offset:
            return kernel
        kp_current = self._require(kp_current, "kp_current")
        kp_goal = self._require(kp_goal, "kp_goal")
        if self.pick_relative_graph:
            # The pick pixel's centre in the keypoints' [-1, 1] frame, broadcast over vertices.
            pick_xy = pixels_to_keypoints(pick_rc.to(kp_current.dtype) + 0.5, *query.shape[-2:])[:, None]
            kp_current = torch.cat([kp_current, kp_current - pick_xy], dim=-1)
            kp_goal = torch.cat([kp_goal, kp_goal - pick_xy], dim=-1)
        encoder_g = self.encoder_t if self.shared_encoder else self.encoder_g
        return kernel + encoder_g(kp_goal) - self.encoder_t(kp_current)

    def place_logits(
        self,
        query: Tensor,
        key: Tensor,
        pick_rc: Tensor,
        kp_current: Tensor | None,
        kp_goal: Tensor | None,
        masked: bool = True,
    ) -> Tensor:
        """Correlate the key map with the place kernel, then mask with M_g (graph model, unless
        ``masked=False``)."""
        kernel = self.place_kernel(query, pick_rc, kp_current, kp_goal)
        logits = cross_correlate(key, kernel)
        if self.use_masks and masked:
            logits = logits * self.mask(self._require(kp_goal, "kp_goal"), *logits.shape[-2:])
        return logits

    # -- whole model -------------------------------------------------------------------------
    def forward(
        self,
        current: Tensor,
        goal: Tensor,
        kp_current: Tensor | None,
        kp_goal: Tensor | None,
        pick_rc: Tensor,
        extra: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """(B, 3, H, W) x2, keypoints, (B, 2) long pick pixel -> (B, H, W) pick, place logits.

        ``pick_rc`` is the oracle pick during training (teacher forcing); see ``predict``.
        """
        pick_map, query, key = self.feature_maps(current, goal, extra)
        pick = self.pick_logits(pick_map, kp_current)
        place = self.place_logits(query, key, pick_rc, kp_current, kp_goal)
        return pick, place

    @torch.no_grad()
    def predict(
        self,
        current: Tensor,
        goal: Tensor,
        kp_current: Tensor | None,
        kp_goal: Tensor | None,
        pick_mask: bool = True,
        place_mask: bool = True,
        symmetries: Sequence[Symmetry] = SYMMETRIES["none"],
        extra: Tensor | None = None,
        pick_weight: Tensor | None = None,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Greedy inference: argmax pick, then place given that pick (FCNs run once).

        ``pick_mask`` / ``place_mask`` False leave M_t / M_g out (a model trained with them).
        With more than the identity in ``symmetries`` (``model.symmetry``), the images and
        keypoints are transformed by each, all views go through the FCNs as one batch, and the
        pick and place probabilities, turned back, are averaged before each argmax; the maps
        returned are then log-probabilities. ``pick_weight`` (B, H, W), >= 0, multiplies the pick
        probabilities before the argmax (a sample whose weights are all zero is left as it is);
        the pick map returned is then weighted too.
        Returns (pick_rc, place_rc) as (B, 2) long (row, col) and the two (B, H, W) logit maps.
        """
        if tuple(symmetries) == SYMMETRIES["none"]:
            pick_map, query, key = self.feature_maps(current, goal, extra)
            pick = _weighted(self.pick_logits(pick_map, kp_current, masked=pick_mask), pick_weight, log=True)
            pick_rc = argmax_rc(pick)
            place = self.place_logits(query, key, pick_rc, kp_current, kp_goal, masked=place_mask)
            return pick_rc, argmax_rc(place), pick, place

        views = len(symmetries)
        size = current.shape[-1]

        def stacked(x: Tensor | None, transform) -> Tensor | None:
            return None if x is None else torch.cat([transform(x, s) for s in symmetries])

        def mean_probability(logits: Tensor) -> Tensor:
            probs = F.softmax(logits.flatten(1), dim=1).view_as(logits).chunk(views)
            return torch.stack([invert_images(p, s) for p, s in zip(probs, symmetries, strict=True)]).mean(0)

        kp_current_v = stacked(kp_current, transform_points)
        kp_goal_v = stacked(kp_goal, transform_points)
        pick_map, query, key = self.feature_maps(
            stacked(current, transform_images),
            stacked(goal, transform_images),
            stacked(extra, transform_images),
        )
        pick = mean_probability(self.pick_logits(pick_map, kp_current_v, masked=pick_mask))
        pick = _weighted(pick, pick_weight, log=False)
        pick_rc = argmax_rc(pick)
        pick_rc_v = torch.cat([transform_pixels(pick_rc, size, s) for s in symmetries])
        place = mean_probability(
            self.place_logits(query, key, pick_rc_v, kp_current_v, kp_goal_v, masked=place_mask)
        )
        return pick_rc, argmax_rc(place), pick.log(), place.log()
