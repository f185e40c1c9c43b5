"""Graph-Transporter as a LeRobot policy.

The network (``model.transporter.GraphTransporterNet``) works in pixels; this wrapper turns the
dataset's actions (metres on the table) into pixel labels and the predicted pixels back into
metres, both through ``gym_deformable.camera``, the one mapping the env, dataset and policy share.
"""

from __future__ import annotations

import logging
from contextvars import ContextVar
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from gym_deformable import camera
from gym_deformable.state import MAX_BEADS, unpack_environment_state
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor

from lerobot_graph_transporter.configuration_graph_transporter import GraphTransporterConfig
from lerobot_graph_transporter.model.augmentation import PlanarTransform, random_planar_transform
from lerobot_graph_transporter.model.chain import (
    FRACTION_CHANNELS,
    displacement_map,
    fraction_maps,
    image_transfer,
)
from lerobot_graph_transporter.model.keypoints import KeypointDetector, pixels_to_keypoints
from lerobot_graph_transporter.model.symmetry import SYMMETRIES
from lerobot_graph_transporter.model.transporter import (
    GraphTransporterNet,
    argmax_rc,
    pixel_cross_entropy,
)

_LOADING_CHECKPOINT: ContextVar[bool] = ContextVar("graph_transporter_loading_checkpoint", default=False)
"""True inside ``from_pretrained``: the checkpoint's own weights hold the detector, so
``detector_path`` (kept in the config as provenance) need not exist where a checkpoint is loaded."""


def table_to_pixel_index(xy: Tensor, height: int, width: int) -> Tensor:
    """Metres -> integer (row, col) of the pixel that contains the point, clamped to the image."""
    rc = camera.table_to_pixel(xy.detach().cpu().double().numpy(), image_size=height)
    rc = torch.from_numpy(np.floor(rc)).long().to(xy.device)
    rc[..., 0].clamp_(0, height - 1)
    rc[..., 1].clamp_(0, width - 1)
    return rc


def pixel_index_to_table(rc: Tensor, image_size: int = camera.IMAGE_SIZE) -> Tensor:
    """Integer (row, col) -> metres at the pixel centre."""
    xy = camera.pixel_to_table(rc.detach().cpu().double().numpy() + 0.5, image_size=image_size)
    return torch.from_numpy(xy).float().to(rc.device)


def ground_truth_keypoints(
    env_state: Tensor, num_keypoints: int, height: int, width: int
) -> tuple[Tensor, Tensor]:
    """Bead positions sub-sampled evenly along the chain to ``num_keypoints`` (current, goal)."""
    cur_out, goal_out = [], []
    for vec in env_state.detach().cpu().numpy():
        current, goal, is_ring = unpack_environment_state(vec)
        n = len(current)
        if is_ring:
            idx = np.floor(np.arange(num_keypoints) * n / num_keypoints).astype(int)
        else:
            idx = np.round(np.linspace(0, n - 1, num_keypoints)).astype(int)
        cur_out.append(camera.table_to_pixel(current[idx], image_size=height))
        goal_out.append(camera.table_to_pixel(goal[idx], image_size=height))
    cur = torch.from_numpy(np.stack(cur_out)).float().to(env_state.device)
    goal = torch.from_numpy(np.stack(goal_out)).float().to(env_state.device)
    return pixels_to_keypoints(cur, height, width), pixels_to_keypoints(goal, height, width)


class GraphTransporterPolicy(PreTrainedPolicy):
    """Pick-and-place from a current and a goal image (LeRobot policy ``graph_transporter``)."""

    config_class = GraphTransporterConfig
    name = "graph_transporter"

    def __init__(self, config: GraphTransporterConfig, **kwargs: Any):
        # make_policy passes dataset_stats= and dataset_meta=; normalisation is identity here.
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.net = GraphTransporterNet(
            num_keypoints=config.num_keypoints,
            crop_size=config.crop_size,
            fcn_width=config.fcn_width,
            fcn_depth=config.fcn_depth,
            kernel_channels=config.kernel_channels,
            gcn_hidden=config.gcn_hidden,
            mask_inv_std=1.0 / config.mask_std,
            use_graph=config.use_graph,
            knn=config.knn,
            pick_relative_graph=config.pick_relative_graph,
            use_masks=config.keypoint_masks,
            use_offset=config.graph_offset,
            shared_encoder=config.shared_graph_encoder,
            extra_channels=FRACTION_CHANNELS if config.chain_channels else 0,
        )
        self.detector: KeypointDetector | None = None
        if config.use_graph and config.keypoint_source == "learned":
            self.detector = KeypointDetector(
                num_keypoints=config.num_keypoints,
                in_channels=3,
                width=config.detector_width,
                inv_std=1.0 / config.mask_std,
            )
            if config.detector_path and not _LOADING_CHECKPOINT.get():
                self.load_detector(config.detector_path)
            elif not config.train_detector and not _LOADING_CHECKPOINT.get():  # a checkpoint's own is kept
                logging.getLogger(__name__).warning(
                    "train_detector=false without detector_path: the keypoint detector stays at its "
                    "random initial weights. Give --policy.detector_path (`graph-transporter "
                    "pretrain-detector` makes one) or leave train_detector true to train it jointly"
                )
            if not config.train_detector:
                self.detector.requires_grad_(False)
        if config.se2_augmentation:
            # The augmentation's own random stream (seed, draws so far), saved with the weights:
            # a resumed run goes on drawing what an uninterrupted one would, where torch's global
            # RNG, though LeRobot restores it, is drawn from again when the data loader restarts.
            # Drawn last, so the weights start as they would without it.
            seed = int(torch.randint(0, 2**62, (), dtype=torch.int64))
            self.register_buffer("augmentation_stream", torch.tensor([seed, 0], dtype=torch.int64))

    # -- LeRobot API -------------------------------------------------------------------------

    def get_optim_params(self) -> list[dict]:
        """Two Adam groups: the policy at ``optimizer_lr`` and a jointly trained detector at
        ``detector_lr`` (LeRobot's scheduler scales both by the same factor)."""
        detector = {id(p) for p in self.detector.parameters()} if self.detector is not None else set()
        policy_params = [p for p in self.parameters() if p.requires_grad and id(p) not in detector]
        groups = [{"params": policy_params}]
        if self.detector is not None and self.config.train_detector:
            groups.append(
                {
                    "params": [p for p in self.detector.parameters() if p.requires_grad],
                    "lr": self.config.detector_lr,
                }
            )
        return groups

    def reset(self) -> None:
        """No state is carried between steps: every action depends on the current images."""

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        return self.select_action(batch).unsqueeze(1)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs: Any) -> Tensor:
        """Returns ``(B, 4)`` = [pick_x, pick_y, place_x, place_y] in metres on the table."""
        current, goal, _, _ = self._images(batch)
        kp_current, kp_goal = self._keypoints(batch, current, goal)
        extra = self._chain_maps(batch, current, goal)
        self.config.validate_place_source()
        transfers = self._transfers(batch, current, goal)  # one chain reading for both settings
        weight = self._pick_weight(batch, current, goal, transfers)
        pick_rc, place_rc, _, _ = self._predict(current, goal, kp_current, kp_goal, extra, weight)
        if self.config.place_source == "chain":
            place_rc = self._chain_place(current, pick_rc, place_rc, transfers)
        size = current.shape[-2]
        return torch.cat([pixel_index_to_table(pick_rc, size), pixel_index_to_table(place_rc, size)], dim=-1)

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        current, goal, next_image, next_valid = self._images(batch)
        height, width = current.shape[-2:]
        action = batch["action"]
        if action.dim() == 3:  # (B, 1, 4) if someone sets action delta indices
            action = action[:, 0]
        pick_rc = table_to_pixel_index(action[:, :2], height, width)
        place_rc = table_to_pixel_index(action[:, 2:], height, width)

        augment = None
        if self.training and self.config.se2_augmentation:
            augment = self._augmentation(batch, pick_rc, place_rc, height, width)
            current, goal = augment.images(current), augment.images(goal)
            if next_image is not None:
                next_image = augment.images(next_image)
            pick_rc = augment.pixels(pick_rc, height, width)
            place_rc = augment.pixels(place_rc, height, width)

        kp_current, kp_goal = self._keypoints(batch, current, goal, augment)
        extra = self._chain_maps(batch, current, goal)  # from the images as augmented
        pick_logits, place_logits = self.net(current, goal, kp_current, kp_goal, pick_rc, extra)
        pick_loss = pixel_cross_entropy(pick_logits, pick_rc)
        place_loss = pixel_cross_entropy(place_logits, place_rc)
        loss = pick_loss + place_loss
        info: dict[str, float] = {"pick_loss": pick_loss.item(), "place_loss": place_loss.item()}

        if self.detector is not None and self.config.learns_keypoints and next_image is not None:
            recon = self.detector.reconstruction_loss(current, next_image, next_valid)
            loss = loss + self.config.keypoint_loss_weight * recon
            info["keypoint_loss"] = recon.item()

        with torch.no_grad():
            info["pick_px_error"] = _argmax_error(pick_logits, pick_rc)
            info["place_px_error"] = _argmax_error(place_logits, place_rc)
        return loss, info

    def generate_model_card(
        self,
        dataset_repo_id: str,
        model_type: str,
        license: str | None,
        tags: list[str] | None,
        cfg: Any = None,
        dataset_meta: Any = None,
    ):
        """Our own card (used by ``push_model_to_hub``): plugin, install, eval commands, data,
        training config and, when a ``results.json`` sits beside the run, measured metrics."""
        from huggingface_hub import ModelCard, ModelCardData

        from lerobot_graph_transporter.hub import find_metrics, model_card_text

        train_summary = {}
        if cfg is not None:
            train_summary = {"steps": cfg.steps, "batch_size": cfg.batch_size, "seed": cfg.seed}
        card_data = ModelCardData(
            license=license or "apache-2.0",
            library_name="lerobot",
            pipeline_tag="robotics",
            tags=sorted(
                set(tags or []) | {"robotics", "lerobot", model_type, "graph-transporter", "deformable"}
            ),
            model_name=model_type,
            datasets=dataset_repo_id,
        )
        text = model_card_text(
            self.config.repo_id,
            self.config,
            dataset_repo_id,
            train_summary,
            find_metrics(getattr(cfg, "output_dir", None)),
        )
        return ModelCard(f"---\n{card_data.to_yaml()}\n---\n\n{text}")

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        """As LeRobot's, but a checkpoint trained without ``chain_channels`` loads into a model with
        them: each FCN's first convolution gets zero weights for the new input maps, so the model
        starts acting exactly as the checkpoint did."""
        from safetensors.torch import load_file

        state = load_file(model_file, device="cpu")
        own = model.state_dict()
        widened = []
        for name, tensor in state.items():
            target = own.get(name)
            if (
                target is not None
                and name.startswith("net.")
                and name.endswith("stem.0.weight")
                and tensor.dim() == 4
                and target.shape[1] > tensor.shape[1]
                and target.shape[:1] + target.shape[2:] == tensor.shape[:1] + tensor.shape[2:]
            ):
                pad = torch.zeros(tensor.shape[0], target.shape[1] - tensor.shape[1], *tensor.shape[2:])
                state[name] = torch.cat([tensor, pad.to(tensor.dtype)], dim=1)
                widened.append(name)
        if not widened:
            return super()._load_as_safetensor(model, model_file, map_location, strict)
        missing, unexpected = model.load_state_dict(state, strict=strict)
        log = logging.getLogger(__name__)
        log.info("chain_channels: %d input convolutions widened with zero weights", len(widened))
        if missing or unexpected:
            log.warning("missing keys %s, unexpected keys %s", missing, unexpected)
        return model.to(map_location) if map_location != "cpu" else model

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, *args: Any, **kwargs: Any):
        """As LeRobot's, with errors that say what is wrong with a local checkpoint and how to fix it."""
        from huggingface_hub.errors import LocalEntryNotFoundError

        from lerobot_graph_transporter.hub import check_local_checkpoint

        if kwargs.get("config") is None:  # LeRobot's base-class load leaves a temp file behind
            loading = {k: v for k, v in kwargs.items() if k not in ("config", "strict")}
            kwargs["config"] = load_config(pretrained_name_or_path, **loading)
        else:
            check_local_checkpoint(pretrained_name_or_path, needs_config=False)
        token = _LOADING_CHECKPOINT.set(True)
        try:
            return super().from_pretrained(pretrained_name_or_path, *args, **kwargs)
        except LocalEntryNotFoundError as e:
            raise _not_in_the_cache(pretrained_name_or_path) from e
        finally:
            _LOADING_CHECKPOINT.reset(token)

    # -- helpers -----------------------------------------------------------------------------

    def _images(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor | None, Tensor | None]:
        """Current and goal images (B,3,H,W); plus the next frame when the dataset was asked
        for two observation steps (delta indices [0, 1]) to train the keypoint detector."""
        for key in (self.config.image_key, self.config.goal_image_key):
            if key not in batch:
                raise KeyError(
                    f"Graph-Transporter needs {key!r} in its input; got {sorted(batch)}. Check that the "
                    "env or dataset provides a current and a goal image (graph-transporter generate, "
                    "--env.type=deformable)."
                )
        current = batch[self.config.image_key]
        goal = batch[self.config.goal_image_key]
        expected = tuple(self.config.input_features[self.config.image_key].shape)
        for key, image in ((self.config.image_key, current), (self.config.goal_image_key, goal)):
            if tuple(image.shape[-3:]) != expected:
                raise ValueError(
                    f"{key} has shape {tuple(image.shape[-3:])} but this checkpoint was trained on "
                    f"{expected} images. Use an env / dataset rendered at that size, or train a "
                    "new policy on this data."
                )
        next_image = next_valid = None
        # Slices of the stacked (B, T, C, H, W) tensors are made contiguous: strided inputs send
        # CPU convolutions down a slow path.
        if current.dim() == 5:
            if current.shape[1] > 1:
                next_image = current[:, 1].contiguous()
                pad = batch.get(f"{self.config.image_key}_is_pad")
                next_valid = ~pad[:, 1] if pad is not None else None
            current = current[:, 0].contiguous()
        if goal.dim() == 5:
            goal = goal[:, 0].contiguous()
        return current, goal, next_image, next_valid

    def _augmentation(
        self, batch: dict[str, Tensor], pick_rc: Tensor, place_rc: Tensor, height: int, width: int
    ) -> PlanarTransform:
        """A random rotation and shift per sample that keep the labels and, when the batch has
        the simulator state, every current and goal bead inside the image (2 px margin)."""
        labels = torch.stack([pick_rc, place_rc], dim=1).float() + 0.5
        points = [pixels_to_keypoints(labels, height, width)]
        state = batch.get(self.config.env_state_key)
        if state is not None:
            beads_current, beads_goal = ground_truth_keypoints(
                state[:, 0] if state.dim() == 3 else state, MAX_BEADS, height, width
            )
            points += [beads_current.to(labels.device), beads_goal.to(labels.device)]
        seed, draws = (int(v) for v in self.augmentation_stream.tolist())
        self.augmentation_stream[1] += 1
        return random_planar_transform(
            torch.cat(points, dim=1),
            max_shift=2 * self.config.augmentation_shift_px / width,
            margin=4 / width,
            generator=torch.Generator().manual_seed(seed + draws),
        )

    def _keypoints(
        self,
        batch: dict[str, Tensor],
        current: Tensor,
        goal: Tensor,
        augment: PlanarTransform | None = None,
    ) -> tuple[Tensor | None, Tensor | None]:
        if not self.config.use_graph:
            return None, None
        height, width = current.shape[-2:]
        if self.config.keypoint_source == "ground_truth":
            state = batch[self.config.env_state_key]
            if state.dim() == 3:
                state = state[:, 0]
            kp_current, kp_goal = ground_truth_keypoints(state, self.config.num_keypoints, height, width)
            if augment is not None:  # the beads move with the augmented images
                kp_current, kp_goal = augment.points(kp_current), augment.points(kp_goal)
            return kp_current, kp_goal
        assert self.detector is not None
        # The policy receives detached keypoints: the detector learns from reconstruction only,
        # so the policy loss cannot collapse the keypoints onto the oracle's labels.
        with torch.no_grad():
            both = self.detector.keypoints(torch.cat([current, goal], dim=0))
        return both[: len(current)], both[len(current) :]

    def keypoints(self, batch: dict[str, Tensor]) -> tuple[Tensor | None, Tensor | None]:
        """The keypoints (x, y in [-1, 1]) the policy uses for a batch; for figures and checks."""
        current, goal, _, _ = self._images(batch)
        return self._keypoints(batch, current, goal)

    def heatmaps(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Pick and place probability maps and the chosen pixels, for figures (the pick map
        weighted as ``pick_prior`` says; the place as the model's map, not ``place_source``)."""
        current, goal, _, _ = self._images(batch)
        kp_current, kp_goal = self._keypoints(batch, current, goal)
        pick_rc, place_rc, pick_logits, place_logits = self._predict(
            current,
            goal,
            kp_current,
            kp_goal,
            self._chain_maps(batch, current, goal),
            self._pick_weight(batch, current, goal),
        )
        return (
            F.softmax(pick_logits.flatten(1), -1).view_as(pick_logits),
            F.softmax(place_logits.flatten(1), -1).view_as(place_logits),
            pick_rc,
            place_rc,
        )

    def _object_kinds(self, batch: dict[str, Tensor], setting: str) -> list[tuple[bool, int]]:
        """(closed chain?, bead count) per sample, from the environment state; its bead positions
        are not used."""
        state = batch.get(self.config.env_state_key)
        if state is None:
            raise KeyError(
                f"{setting} reads the object's kind from {self.config.env_state_key!r}, "
                f"which is not in the input; got {sorted(batch)}"
            )
        state = (state[:, 0] if state.dim() == 3 else state).detach().cpu().numpy()
        kinds = []
        for vec in state:
            beads, _, is_ring = unpack_environment_state(vec)
            kinds.append((is_ring, len(beads)))
        return kinds

    @staticmethod
    def _numpy_images(*images: Tensor) -> list[np.ndarray]:
        return [x.detach().cpu().permute(0, 2, 3, 1).float().numpy() for x in images]

    def _chain_maps(self, batch: dict[str, Tensor], current: Tensor, goal: Tensor) -> Tensor | None:
        """``chain_channels``: the (B, 4, H, W) arc-length maps of ``model.chain.fraction_maps``."""
        if not self.config.chain_channels:
            return None
        self.config.validate_chain_links()
        kinds = self._object_kinds(batch, "chain_channels=true")
        maps = [
            fraction_maps(cur, gol, closed, count, links=self.config.chain_links)
            for cur, gol, (closed, count) in zip(*self._numpy_images(current, goal), kinds, strict=True)
        ]
        return torch.from_numpy(np.stack(maps)).to(current.device)

    def _transfers(self, batch: dict[str, Tensor], current: Tensor, goal: Tensor) -> list | None:
        """Per sample, ``model.chain.image_transfer`` of its images (None where one shows no
        object), when ``place_source`` or ``pick_prior`` is ``"chain"``; else None."""
        self.config.validate_pick_prior()
        self.config.validate_chain_links()
        if self.config.place_source != "chain" and self.config.pick_prior != "chain":
            return None
        setting = f"place_source={self.config.place_source!r}, pick_prior={self.config.pick_prior!r}"
        kinds = self._object_kinds(batch, setting)
        return [
            image_transfer(cur, gol, closed, count, links=self.config.chain_links)
            for cur, gol, (closed, count) in zip(*self._numpy_images(current, goal), kinds, strict=True)
        ]

    def _pick_weight(
        self, batch: dict[str, Tensor], current: Tensor, goal: Tensor, transfers: list | None = None
    ) -> Tensor | None:
        """``pick_prior="chain"``: (B, H, W) distance of each object pixel to its chain target
        (``model.chain.displacement_map`` on ``transfers``, ``_transfers``' chains, built here when
        not given), all ones where an image shows no object; else None."""
        self.config.validate_pick_prior()
        if self.config.pick_prior != "chain":
            return None
        if transfers is None:
            transfers = self._transfers(batch, current, goal)
        kinds = self._object_kinds(batch, "pick_prior='chain'")
        maps = []
        for cur, gol, (closed, count), transfer in zip(
            *self._numpy_images(current, goal), kinds, transfers, strict=True
        ):
            weight = None if transfer is None else displacement_map(cur, gol, closed, count, transfer)
            maps.append(np.ones(cur.shape[:2], dtype=np.float32) if weight is None else weight)
        return torch.from_numpy(np.stack(maps)).to(current.device)

    def _chain_place(
        self,
        current: Tensor,
        pick_rc: Tensor,
        place_rc: Tensor,
        transfers: list,
    ) -> Tensor:
        """``place_source="chain"``: the pick carried along the object (``model.chain``); the
        model's place where an image shows no object."""
        height, width = current.shape[-2:]
        out = place_rc.clone()
        for i, transfer in enumerate(transfers):
            if transfer is not None:
                rc = transfer.place(pick_rc[i].cpu().numpy())
                out[i, 0] = int(np.clip(np.floor(rc[0]), 0, height - 1))
                out[i, 1] = int(np.clip(np.floor(rc[1]), 0, width - 1))
        return out

    def _predict(
        self,
        current: Tensor,
        goal: Tensor,
        kp_current: Tensor | None,
        kp_goal: Tensor | None,
        extra: Tensor | None = None,
        pick_weight: Tensor | None = None,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        # Read at every call, so that ``config.inference_masks`` (and ``test_time_augmentation``)
        # set on a loaded policy applies.
        self.config.validate_test_time_augmentation()
        return self.net.predict(
            current,
            goal,
            kp_current,
            kp_goal,
            pick_mask=self.config.pick_mask_at_inference,
            place_mask=self.config.place_mask_at_inference,
            symmetries=SYMMETRIES[self.config.test_time_augmentation],
            extra=extra,
            pick_weight=pick_weight,
        )

    def load_detector(self, path: str | Path) -> None:
        """Load pretrained detector weights (a ``.safetensors`` file of its state dict), with an
        error that says what to change when the file is not one, or was made with other settings."""
        import json

        from safetensors import SafetensorError
        from safetensors.torch import load_file

        path = Path(path)
        make = (
            "make one with `graph-transporter pretrain-detector --root <dataset> --repo-id <id> "
            f"--output {path}`"
        )
        if path.is_dir():
            raise ValueError(f"--policy.detector_path {path} is a folder; give the .safetensors file itself")
        if not path.is_file():
            raise FileNotFoundError(f"--policy.detector_path {path} does not exist; {make}")
        try:
            weights = load_file(str(path))
        except SafetensorError as e:
            raise ValueError(f"--policy.detector_path {path} is not a .safetensors file ({e}); {make}") from e
        assert self.detector is not None
        ours = self.detector.state_dict()
        clashes = [k for k in ours.keys() & weights.keys() if ours[k].shape != weights[k].shape]
        missing, unexpected = ours.keys() - weights.keys(), weights.keys() - ours.keys()
        if clashes or missing or unexpected:
            from lerobot_graph_transporter.keypoint_pretraining import report_path

            report = report_path(path)  # pretrain-detector's, with the settings it was made with
            made = json.loads(report.read_text()).get("settings", {}) if report.is_file() else {}
            flags = {"num_keypoints": made.get("num_keypoints"), "detector_width": made.get("width")}
            hint = " ".join(f"--policy.{k}={v}" for k, v in flags.items() if v is not None) or (
                "the --policy.num_keypoints and --policy.detector_width it was made with"
            )
            raise ValueError(
                f"--policy.detector_path {path} holds a keypoint detector of other settings than this "
                f"policy's (num_keypoints {self.config.num_keypoints}, detector_width "
                f"{self.config.detector_width}): train with {hint}"
            )
        self.detector.load_state_dict(weights)


def _argmax_error(logits: Tensor, target_rc: Tensor) -> float:
    return (argmax_rc(logits) - target_rc).float().norm(dim=-1).mean().item()


def load_config(pretrained_name_or_path: str | Path, **loading: Any) -> GraphTransporterConfig:
    """A checkpoint's config (a folder or a Hub id), with the errors that say what is wrong with a
    local checkpoint or an id the offline cache lacks; to change before the weights load (their
    device: ``from_pretrained(path, config=...)``)."""
    from huggingface_hub.errors import LocalEntryNotFoundError

    from lerobot_graph_transporter.hub import check_local_checkpoint

    check_local_checkpoint(pretrained_name_or_path)
    try:
        return GraphTransporterConfig.from_pretrained(pretrained_name_or_path, **loading)
    except LocalEntryNotFoundError as e:
        raise _not_in_the_cache(pretrained_name_or_path) from e


def _not_in_the_cache(name: str | Path) -> FileNotFoundError:
    """huggingface_hub's error says neither which repo nor why."""
    return FileNotFoundError(
        f"{name} is no local checkpoint folder, and the Hugging Face cache does not hold it while "
        f"downloads are off (HF_HUB_OFFLINE=1, or no network): fetch it once online (`hf download "
        f"{name}`) or give its folder"
    )
