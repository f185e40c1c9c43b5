"""Configuration of the Graph-Transporter policy (registered with LeRobot as ``graph_transporter``)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import draccus
from huggingface_hub.constants import CONFIG_NAME
from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.configs.types import FeatureType
from lerobot.optim import AdamConfig
from lerobot.optim.schedulers import CosineDecayWithWarmupSchedulerConfig

from lerobot_graph_transporter.config_errors import reported
from lerobot_graph_transporter.inference_overrides import (
    CHAIN_LINKS,
    INFERENCE_MASKS,
    INFERENCE_SETTINGS,
    PICK_PRIORS,
    PLACE_SOURCES,
    TEST_TIME_AUGMENTATIONS,
)

__all__ = [
    "CHAIN_LINKS",
    "INFERENCE_MASKS",
    "INFERENCE_SETTINGS",
    "KEYPOINT_SOURCES",
    "PICK_PRIORS",
    "PLACE_SOURCES",
    "TEST_TIME_AUGMENTATIONS",
    "GraphTransporterConfig",
]

KEYPOINT_SOURCES = ("learned", "ground_truth")


@PreTrainedConfig.register_subclass("graph_transporter")
@dataclass
class GraphTransporterConfig(PreTrainedConfig):
    """Graph-Transporter (Deng et al. 2023) with the paper's "Transporter without graph" ablation.

    Inputs are the current and goal top-down RGB images (and, for ``keypoint_source=
    "ground_truth"``, the bead positions in ``observation.environment_state``). The output is one
    pick-and-place action ``[pick_x, pick_y, place_x, place_y]`` in metres on the table.

    Args:
        image_key: Dataset / env key of the current top-down image.
        goal_image_key: Dataset / env key of the goal image.
        env_state_key: Key of the packed bead positions (see ``gym_deformable.state``).
        use_graph: True is Graph-Transporter. False is the paper's ablation baseline: no
            keypoint masks and the place kernel is the query crop alone.
        keypoint_source: ``"learned"`` (the paper: an unsupervised Kulkarni-style detector) or
            ``"ground_truth"`` (beads from the simulator, sub-sampled to ``num_keypoints``; an
            upper bound for diagnosis, unavailable on a real robot).
        num_keypoints: Graph vertices per image (the paper uses 16).
        knn: Each vertex is joined to this many nearest vertices (the paper: 2).
        pick_relative_graph: Not in the paper (default False). Each graph vertex also gets its
            offset from the pick point, so the place-kernel offset K_g - K_t depends on which
            part of the object is picked; the paper's offset is the same for every pick, which
            leaves a straight rope's two ends interchangeable (docs/design.md).
        keypoint_masks: The paper's masks (default True): the pick map is multiplied by M_t and
            the place map by M_g. False is an ablation, not in the paper: the graph's place-kernel
            offset stays and the masks go. With ``use_graph=False`` there are no masks either way.
        graph_offset: The paper's graph offset (default True): the place kernel is the query crop
            plus K_g - K_t from the two graph encoders. False is the other half of that ablation,
            not in the paper: the masks stay, the offset and its encoders go. It cannot be False
            together with ``keypoint_masks`` (that is the baseline, ``use_graph=False``).
        shared_graph_encoder: Not in the paper (default False, the paper's two encoders). One
            graph encoder E for both graphs, so the offset is E(goal) - E(current): zero when the
            current keypoints are the goal's, with no part that is the same for every frame. With
            the paper's two encoders our trained offsets are nothing but such a part, to within
            0.2 % of their norm (``scripts/diagnose_place_kernel.py``, docs/benchmarks.md section 3).
        inference_masks: Not in the paper; training is unchanged. Which of the masks the trained
            model applies when it acts (``select_action``, so ``lerobot-eval`` and the imitation
            error too): ``"as_trained"`` (default: the paper's M_t and M_g if ``keypoint_masks``),
            ``"pick_only"`` (M_t kept, the goal mask M_g left out) or ``"none"``. Learned goal
            keypoints miss some of the beads the oracle places at, and M_g hides those places: over two
            training seeds at step 4,000 on 2,400 tasks, the trained models run with ``"none"``
            went from 34 % to 48.5 % (rope) and from 34 % to 42.5 % (ring) success, and
            ``"pick_only"`` did as well (docs/benchmarks.md section 3). Needs a model trained with
            ``keypoint_masks``.
        test_time_augmentation: Not in the paper; training is unchanged. ``"none"`` (default) acts
            on the images as they are; ``"rotations"`` (4 views) and ``"dihedral"`` (8: the
            quarter turns, each also mirrored) run the model on the images and keypoints turned
            and mirrored, and average the pick and place probabilities, turned back, before each
            argmax (``model.symmetry``). It costs that many forward passes per action
            (docs/benchmarks.md section 3 has what it measures). Needs square images.
        place_source: Not in the paper; training is unchanged. ``"model"`` (default) places at
            the place map's argmax. ``"chain"`` keeps the model's pick and places by geometry
            (``model.chain``): the object's pixels in the current and goal images are ordered
            into a chain each, and the pick is carried to the same arc-length position on the
            goal chain. The place map cannot tell how far along the rope a picked bead is, which
            decides its target on shapes with corners (docs/benchmarks.md section 3). Reads the
            object's kind (rope or ring: open or closed chain) and its bead count from the
            environment state's first two numbers, never the bead positions.
        pick_prior: Not in the paper; training is unchanged. ``"none"`` (default) picks at the
            pick map's argmax. ``"chain"`` multiplies the pick probabilities by each object
            pixel's distance to its target along the chains of ``place_source="chain"``
            (``model.chain.displacement_map``, zero off the object) before the argmax: the oracle
            picks the bead farthest from its goal, and on the rope's N goals the learned pick
            map alone rarely finds it (docs/benchmarks.md section 3). Reads the environment state
            as ``place_source`` does.
        chain_links: Not in the paper; how ``model.chain`` joins an image's object points into
            the chains of ``place_source``, ``pick_prior`` and ``chain_channels``. ``"straight"``
            (default): the shortest chain by straight distances. ``"on_object"``: a link whose
            segment crosses the table costs up to 11 times its length (``model.chain.
            link_lengths``), so a bunched rope's chain follows the rope instead of zigzagging
            between strokes that lie closer than its points are spaced. ``"hue"``: no chain is
            guessed; each point's place along the object is read from its colour (``model.chain.
            HueTransfer``), for images whose beads are each in their own hue (``generate
            --bead-colors hue``, ``--env.bead_colors=hue``); one-colour images raise an error.
        mask_std: Standard deviation of the Gaussian masks M_t and M_g, in the [-1, 1]
            normalised image frame (the authors' code: inverse std 10, i.e. 0.1).
        crop_size: Side of the query crop and of the place kernel, in pixels. The paper's 64 px
            at 1.644 mm/px cover 10.5 cm; our default 32 px at 3.75 mm/px cover 12 cm, the same
            physical context at a quarter of the kernel cost (docs/design.md).
        fcn_width: Channels of the first level of each of the three FCNs (16 keeps a training
            step at batch 8 under a second on 2 CPU cores; docs/benchmarks.md).
        fcn_depth: Down-sampling levels of each FCN; the image side must divide by 2**depth.
            4 at 128 px lets every output pixel see the whole image (the pick compares
            regions far apart) at the cost of depth 3 (docs/benchmarks.md).
        kernel_channels: Output channels of the query and key FCNs (the authors: 3).
        gcn_hidden: Width of both GCN layers (the authors: 64).
        detector_width: Channels of the keypoint detector's convolutions.
        keypoint_loss_weight: Weight of the detector's next-frame reconstruction loss when it is
            trained in the same run as the policy; the policy sees detached keypoints.
        detector_lr: Peak learning rate of the detector's own parameter group when it is trained
            jointly (it follows the same schedule as ``optimizer_lr``). The detector needs a
            larger rate than the policy (docs/benchmarks.md).
        train_detector: Set False to freeze the detector (e.g. after loading ``detector_path``).
        detector_path: Optional ``.safetensors`` file with pretrained detector weights, made by
            ``graph-transporter pretrain-detector`` (the reproduction's default: pretrained,
            then frozen) or ``graph-transporter export-detector``.
        se2_augmentation: Not in the paper (default False). Train on each sample turned by a
            uniformly random angle about the image centre and shifted by up to
            ``augmentation_shift_px`` pixels, images, labels and keypoints alike, as Ravens
            trains its Transporter; a draw that would push a label or a bead out of the image
            is redrawn (``model.augmentation``). Inference is unchanged. Needs square images.
        augmentation_shift_px: Largest shift per axis of ``se2_augmentation``, in pixels.
        chain_channels: Not in the paper (default False). Four more input maps for the three
            FCNs, stacked onto the two images: how far along the object each object pixel is
            (cos and sin of its arc-length phase, current image then goal image, the goal read
            in the direction aligned to the current; ``model.chain.fraction_maps``), so the
            place correlation can match a picked point with the goal point at the same position
            along the rope. Computed from the images (after ``se2_augmentation``) and the object's
            kind and bead count in the environment state, at every training step and action.
            ``lerobot-train --policy.path=CKPT --policy.chain_channels=true`` starts from a
            checkpoint trained without them, the new inputs' weights at zero.
        optimizer_lr ... scheduler_*: Adam and a cosine schedule with warm-up.
    """

    n_obs_steps: int = 1

    image_key: str = "observation.images.top"
    goal_image_key: str = "observation.images.goal"
    env_state_key: str = "observation.environment_state"

    use_graph: bool = True
    keypoint_source: str = "learned"
    num_keypoints: int = 16
    knn: int = 2
    pick_relative_graph: bool = False
    keypoint_masks: bool = True
    graph_offset: bool = True
    shared_graph_encoder: bool = False
    inference_masks: str = "as_trained"
    test_time_augmentation: str = "none"
    place_source: str = "model"
    pick_prior: str = "none"
    chain_links: str = "straight"
    mask_std: float = 0.1
    crop_size: int = 32
    fcn_width: int = 16
    fcn_depth: int = 4
    kernel_channels: int = 3
    gcn_hidden: int = 64

    detector_width: int = 32
    keypoint_loss_weight: float = 1.0
    detector_lr: float = 1e-3
    train_detector: bool = True
    detector_path: str | None = None

    se2_augmentation: bool = False
    chain_channels: bool = False
    augmentation_shift_px: int = 8

    optimizer_lr: float = 3e-4
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0
    scheduler_warmup_steps: int = 200
    scheduler_decay_steps: int = 20_000
    scheduler_decay_lr: float = 1e-5

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            # Images stay in [0, 1]; actions stay in metres (the model works in pixels and
            # converts through gym_deformable.camera, so no statistics are needed).
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ENV": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        with reported("GraphTransporterConfig"):  # draccus would drop the reason
            self._validate()

    def _validate(self) -> None:
        if self.keypoint_source not in KEYPOINT_SOURCES:
            raise ValueError(
                f"keypoint_source must be one of {KEYPOINT_SOURCES}, got {self.keypoint_source!r}"
            )
        positive_ints = {
            "num_keypoints": self.num_keypoints,
            "crop_size": self.crop_size,
            "fcn_width": self.fcn_width,
            "fcn_depth": self.fcn_depth,
            "kernel_channels": self.kernel_channels,
            "gcn_hidden": self.gcn_hidden,
            "detector_width": self.detector_width,
            "knn": self.knn,
        }
        for name, value in positive_ints.items():
            if not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.use_graph and not (self.keypoint_masks or self.graph_offset):
            raise ValueError(
                "keypoint_masks=false with graph_offset=false leaves nothing of the graph: "
                "that is the paper's baseline, use_graph=false (which also skips the keypoints)"
            )
        if self.pick_relative_graph and not self.graph_offset:
            raise ValueError("pick_relative_graph changes the graph offset; it needs graph_offset=true")
        if self.shared_graph_encoder and not (self.use_graph and self.graph_offset):
            raise ValueError(
                "shared_graph_encoder changes the graph offset; it needs use_graph=true and graph_offset=true"
            )
        self.validate_inference_masks()
        self.validate_test_time_augmentation()
        self.validate_place_source()
        self.validate_pick_prior()
        self.validate_chain_links()
        if self.knn >= self.num_keypoints:
            raise ValueError(f"knn ({self.knn}) must be smaller than num_keypoints ({self.num_keypoints})")
        if self.crop_size % 2:
            raise ValueError(f"crop_size must be even (centred on the pick pixel), got {self.crop_size}")
        if not self.mask_std > 0:
            raise ValueError(f"mask_std must be > 0, got {self.mask_std}")
        if not isinstance(self.augmentation_shift_px, int) or self.augmentation_shift_px < 0:
            raise ValueError(
                f"augmentation_shift_px must be an integer >= 0, got {self.augmentation_shift_px!r}"
            )
        if self.keypoint_loss_weight < 0:
            raise ValueError(f"keypoint_loss_weight must be >= 0, got {self.keypoint_loss_weight}")
        if not self.detector_lr > 0:
            raise ValueError(f"detector_lr must be > 0, got {self.detector_lr}")
        if not self.optimizer_lr > 0:
            raise ValueError(f"optimizer_lr must be > 0, got {self.optimizer_lr}")
        if self.n_obs_steps != 1:
            raise ValueError(f"n_obs_steps must be 1 (one current image), got {self.n_obs_steps}")

    def validate_inference_masks(self) -> None:
        """Also called after ``inference_masks`` is changed on a loaded checkpoint's config."""
        if self.inference_masks not in INFERENCE_MASKS:
            raise ValueError(
                f"inference_masks must be one of {INFERENCE_MASKS}, got {self.inference_masks!r}"
            )
        if self.inference_masks != "as_trained" and not (self.use_graph and self.keypoint_masks):
            raise ValueError(
                f"inference_masks={self.inference_masks!r} leaves out masks this model does not have "
                "(it needs use_graph=true and keypoint_masks=true)"
            )

    def validate_test_time_augmentation(self) -> None:
        """Also called after ``test_time_augmentation`` is changed on a loaded checkpoint's config."""
        if self.test_time_augmentation not in TEST_TIME_AUGMENTATIONS:
            raise ValueError(
                f"test_time_augmentation must be one of {TEST_TIME_AUGMENTATIONS}, "
                f"got {self.test_time_augmentation!r}"
            )

    def validate_place_source(self) -> None:
        """Also called after ``place_source`` is changed on a loaded checkpoint's config."""
        if self.place_source not in PLACE_SOURCES:
            raise ValueError(f"place_source must be one of {PLACE_SOURCES}, got {self.place_source!r}")

    def validate_pick_prior(self) -> None:
        """Also called after ``pick_prior`` is changed on a loaded checkpoint's config."""
        if self.pick_prior not in PICK_PRIORS:
            raise ValueError(f"pick_prior must be one of {PICK_PRIORS}, got {self.pick_prior!r}")

    def validate_chain_links(self) -> None:
        """Also called after ``chain_links`` is changed on a loaded checkpoint's config."""
        if self.chain_links not in CHAIN_LINKS:
            raise ValueError(f"chain_links must be one of {CHAIN_LINKS}, got {self.chain_links!r}")

    @property
    def pick_mask_at_inference(self) -> bool:
        """Whether M_t is kept when acting (the net applies it only if it was trained with it)."""
        return self.inference_masks != "none"

    @property
    def place_mask_at_inference(self) -> bool:
        """Whether M_g is kept when acting (likewise)."""
        return self.inference_masks == "as_trained"

    @property
    def learns_keypoints(self) -> bool:
        """Whether the detector is trained in this run (needs the next frame of each sample)."""
        return (
            self.use_graph
            and self.keypoint_source == "learned"
            and self.train_detector
            and self.keypoint_loss_weight > 0
        )

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return CosineDecayWithWarmupSchedulerConfig(
            peak_lr=self.optimizer_lr,
            decay_lr=self.scheduler_decay_lr,
            num_warmup_steps=self.scheduler_warmup_steps,
            num_decay_steps=self.scheduler_decay_steps,
        )

    def validate_features(self) -> None:
        for key in (self.image_key, self.goal_image_key):
            feature = self.input_features.get(key)
            if feature is None or feature.type is not FeatureType.VISUAL:
                raise ValueError(
                    f"Graph-Transporter needs the image feature {key!r}; the inputs are "
                    f"{sorted(self.input_features)}. Generate data with `graph-transporter "
                    "generate` or set --policy.image_key / --policy.goal_image_key."
                )
        current, goal = (
            self.input_features[self.image_key],
            self.input_features[self.goal_image_key],
        )
        if tuple(current.shape) != tuple(goal.shape):
            raise ValueError(
                f"current and goal images must have the same shape, got {current.shape} and {goal.shape}"
            )
        channels, height, width = current.shape
        if channels != 3:
            raise ValueError(f"expected RGB images (3 channels), got shape {current.shape}")
        if height % (2**self.fcn_depth) or width % (2**self.fcn_depth):
            raise ValueError(
                f"image side {height}x{width} must be divisible by 2**fcn_depth = {2**self.fcn_depth}"
            )
        if self.se2_augmentation and height != width:
            # the rotation is a plain 2x2 one in the [-1, 1] frame only for square images
            raise ValueError(f"se2_augmentation needs square images, got {height}x{width}")
        if self.test_time_augmentation != "none" and height != width:
            raise ValueError(f"test_time_augmentation needs square images, got {height}x{width}")
        if self.crop_size > min(height, width):
            raise ValueError(f"crop_size {self.crop_size} exceeds the image size {height}x{width}")
        if self.keypoint_source == "ground_truth" and self.env_state_key not in self.input_features:
            raise ValueError(f"keypoint_source='ground_truth' needs {self.env_state_key!r} among the inputs")
        if "action" not in self.output_features or tuple(self.output_features["action"].shape) != (4,):
            raise ValueError(
                "Graph-Transporter outputs one pick-and-place action of shape (4,); "
                f"got output features {self.output_features}"
            )

    @property
    def observation_delta_indices(self) -> list[int] | None:
        # The detector learns to reconstruct the next frame of the same episode.
        return [0, 1] if self.learns_keypoints else None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, **kwargs: Any) -> PreTrainedConfig:
        """As LeRobot's, without its litter: LeRobot 0.6.1 (``configs/policies.py``) writes the
        fields to a ``NamedTemporaryFile(delete=False)`` to parse them, so every load left a
        ``tmp*.json`` in the temp folder (a thousand a day of tests here). A local checkpoint of
        this policy is decoded from memory instead, into the same config (tested equal), and so is
        a Hub id's config.json once huggingface_hub has it (downloaded or cached); other policies'
        checkpoints, CLI overrides and every error go through LeRobot's loader."""
        if kwargs.get("cli_overrides"):
            return super().from_pretrained(pretrained_name_or_path, **kwargs)
        config_file = Path(str(pretrained_name_or_path)).expanduser() / CONFIG_NAME
        if not config_file.is_file():
            config_file = _hub_config_file(str(pretrained_name_or_path), kwargs)
            if config_file is None:
                return super().from_pretrained(pretrained_name_or_path, **kwargs)
        fields = json.loads(config_file.read_text())
        if fields.get("type") != PreTrainedConfig.get_choice_name(cls):  # LeRobot resolves others
            return super().from_pretrained(pretrained_name_or_path, **kwargs)
        del fields["type"]
        return draccus.decode(cls, fields)


def _hub_config_file(repo_id: str, loading: dict[str, Any]) -> Path | None:
    """The cached config.json of a Hub id, downloaded with the same options LeRobot's loader
    passes; None where it cannot be had (a folder without one, an id absent offline: LeRobot's
    loader then says so in its own words)."""
    from huggingface_hub import hf_hub_download

    if Path(repo_id).expanduser().is_dir():
        return None
    options = ("force_download", "proxies", "token", "cache_dir", "local_files_only", "revision")
    try:
        path = hf_hub_download(
            repo_id=repo_id, filename=CONFIG_NAME, **{k: loading[k] for k in options if k in loading}
        )
    except Exception:  # noqa: BLE001 - every failure is LeRobot's loader's to report
        return None
    return Path(path)
