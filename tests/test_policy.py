"""The LeRobot policy: registration, config validation, shapes, overfitting, save/load."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import TINY_REPO_ID, subprocess_env
from gym_deformable import camera
from gym_deformable.state import ENV_STATE_DIM
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_graph_transporter.configuration_graph_transporter import GraphTransporterConfig
from lerobot_graph_transporter.model.symmetry import SYMMETRIES
from lerobot_graph_transporter.modeling_graph_transporter import (
    GraphTransporterPolicy,
    pixel_index_to_table,
    table_to_pixel_index,
)

SIZE = camera.IMAGE_SIZE


def _features():
    image = PolicyFeature(type=FeatureType.VISUAL, shape=(3, SIZE, SIZE))
    return (
        {
            "observation.images.top": image,
            "observation.images.goal": image,
            "observation.environment_state": PolicyFeature(type=FeatureType.ENV, shape=(ENV_STATE_DIM,)),
        },
        {"action": PolicyFeature(type=FeatureType.ACTION, shape=(4,))},
    )


def small_config(**kwargs) -> GraphTransporterConfig:
    inputs, outputs = _features()
    defaults = dict(fcn_width=8, fcn_depth=3, detector_width=8, crop_size=32, device="cpu")
    defaults.update(kwargs)
    return GraphTransporterConfig(input_features=inputs, output_features=outputs, **defaults)


def test_registered_through_lerobots_factories():
    from lerobot.policies.factory import (
        get_policy_class,
        make_policy_config,
        make_pre_post_processors,
    )

    cfg = make_policy_config("graph_transporter", device="cpu")
    assert isinstance(cfg, GraphTransporterConfig)
    assert get_policy_class("graph_transporter") is GraphTransporterPolicy
    inputs, outputs = _features()
    cfg.input_features, cfg.output_features = inputs, outputs
    pre, post = make_pre_post_processors(cfg)
    names = [type(s).__name__ for s in pre.steps]
    assert "RenameObservationsProcessorStep" in names and "DeviceProcessorStep" in names


def test_plugin_is_found_by_lerobots_discovery():
    """LeRobot imports installed distributions named lerobot_policy_*; ours must be one."""
    import importlib.metadata

    names = {d.metadata.get("Name") for d in importlib.metadata.distributions()}
    assert "lerobot_policy_graph_transporter" in names
    # in a fresh interpreter: importing the plugin alone registers both configs
    code = (
        "import lerobot_policy_graph_transporter\n"
        "from lerobot.configs.policies import PreTrainedConfig\n"
        "from lerobot.envs.configs import EnvConfig\n"
        "print(PreTrainedConfig.get_choice_class('graph_transporter').__name__,"
        " EnvConfig.get_choice_class('deformable').__name__)"
    )
    run = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=subprocess_env(), timeout=300
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["GraphTransporterConfig", "DeformableEnvConfig"]


def test_the_envs_features_are_the_policys_inputs_and_names_lerobot_eval_can_record():
    """lerobot-eval hands the env's features to the policy (through ``features_map``) and, with
    ``--eval.recording=true``, to LeRobotDataset as feature names: a name with '/' (``pixels/top``,
    as LeRobot's own envs name theirs) stopped the recording before its first frame."""
    from lerobot.envs.utils import env_to_policy_features
    from lerobot.scripts.lerobot_eval import _env_features_to_dataset_features
    from lerobot.utils.feature_utils import _validate_feature_names

    from lerobot_graph_transporter.env_config import DeformableEnvConfig

    env = DeformableEnvConfig()
    config = GraphTransporterConfig()
    image = PolicyFeature(type=FeatureType.VISUAL, shape=(3, camera.IMAGE_SIZE, camera.IMAGE_SIZE))
    assert env_to_policy_features(env) == {
        "action": PolicyFeature(type=FeatureType.ACTION, shape=(4,)),
        config.image_key: image,
        config.goal_image_key: image,
        config.env_state_key: PolicyFeature(type=FeatureType.ENV, shape=(ENV_STATE_DIM,)),
    }
    _validate_feature_names(_env_features_to_dataset_features(env.features))  # raises on a '/'


def test_the_command_line_parses_without_importing_lerobot():
    """``graph-transporter --help`` and argument errors come at once: the package and its argument
    parsers import neither lerobot's configs (about 3 s) nor torch (1.5 s) nor the simulation."""
    code = (
        "import sys\n"
        "from lerobot_graph_transporter.cli import build_parser\n"
        "build_parser()\n"
        "import lerobot_graph_transporter as package\n"
        "heavy = ('lerobot', 'torch', 'pybullet', 'lerobot_graph_transporter.modeling_graph_transporter')\n"
        "print([m for m in heavy if m in sys.modules])\n"
        "print(package.GraphTransporterConfig.__name__)"  # the names are still there, on first use
    )
    run = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=subprocess_env(), timeout=300
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.splitlines() == ["[]", "GraphTransporterConfig"]
    import lerobot_graph_transporter
    import lerobot_graph_transporter.model as model

    with pytest.raises(AttributeError, match="no attribute 'Graph'"):
        lerobot_graph_transporter.Graph  # noqa: B018
    # the model package's names, given on first use, are each its module's own
    assert len(model.__all__) == 17
    for name in model.__all__:
        assert getattr(model, name).__name__ == name
        assert getattr(model, name).__module__ == f"lerobot_graph_transporter.model.{model._HOMES[name]}"
    with pytest.raises(AttributeError, match="no attribute 'GCNN'"):
        model.GCNN  # noqa: B018


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"keypoint_source": "magic"}, "keypoint_source"),
        ({"num_keypoints": 0}, "num_keypoints"),
        ({"crop_size": 33}, "crop_size"),
        ({"mask_std": 0.0}, "mask_std"),
        ({"knn": 16}, "knn"),
        ({"optimizer_lr": -1.0}, "optimizer_lr"),
        ({"detector_lr": 0.0}, "detector_lr"),
        ({"augmentation_shift_px": -1}, "augmentation_shift_px"),
        ({"keypoint_masks": False, "graph_offset": False}, "use_graph=false"),
        ({"graph_offset": False, "pick_relative_graph": True}, "pick_relative_graph"),
        ({"graph_offset": False, "shared_graph_encoder": True}, "shared_graph_encoder"),
        ({"use_graph": False, "shared_graph_encoder": True}, "shared_graph_encoder"),
        ({"inference_masks": "goal_only"}, "inference_masks must be one of"),
        ({"use_graph": False, "inference_masks": "none"}, "keypoint_masks=true"),
        ({"keypoint_masks": False, "inference_masks": "pick_only"}, "keypoint_masks=true"),
        ({"test_time_augmentation": "flips"}, "test_time_augmentation must be one of"),
        ({"place_source": "oracle"}, "place_source must be one of"),
        ({"pick_prior": "keypoints"}, "pick_prior must be one of"),
        ({"chain_links": "geodesic"}, "chain_links must be one of"),
        ({"keypoint_loss_weight": -0.1}, "keypoint_loss_weight"),
    ],
)
def test_invalid_config_values_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        small_config(**kwargs)


def test_the_parsers_wrapper_of_a_reported_error_is_one_line_other_errors_keep_their_traceback(
    monkeypatch, capsys
):
    from draccus.utils import ParsingError

    from lerobot_graph_transporter import config_errors

    previous = []
    monkeypatch.setattr(config_errors, "_previous_excepthook", lambda *args: previous.append(args))
    try:
        try:
            small_config(num_keypoints=0)
        except ValueError as reason:
            raise ParsingError("Couldn't instantiate class GraphTransporterConfig") from reason
    except ParsingError as wrapper:
        config_errors._excepthook(ParsingError, wrapper, wrapper.__traceback__)
    assert capsys.readouterr().err.strip() == (
        "ParsingError: Couldn't instantiate class GraphTransporterConfig (the reason is logged above)"
    )
    assert previous == []

    unrelated = RuntimeError("something else")
    config_errors._excepthook(RuntimeError, unrelated, None)
    assert previous == [(RuntimeError, unrelated, None)]
    try:  # the reported error itself, uncaught in a user's script, keeps its traceback too
        small_config(num_keypoints=0)
    except ValueError as error:
        reported = error
        config_errors._excepthook(ValueError, error, error.__traceback__)
    assert previous[-1][1] is reported


def test_missing_goal_image_is_a_clear_error():
    cfg = small_config()
    del cfg.input_features["observation.images.goal"]
    with pytest.raises(ValueError, match="observation.images.goal"):
        cfg.validate_features()


def _image(channels: int = 3, height: int = SIZE, width: int = SIZE) -> PolicyFeature:
    return PolicyFeature(type=FeatureType.VISUAL, shape=(channels, height, width))


@pytest.mark.parametrize(
    "kwargs, features, message",
    [
        ({}, {"observation.images.goal": _image(3, SIZE, SIZE // 2)}, "the same shape"),
        ({}, {"observation.images.top": _image(1), "observation.images.goal": _image(1)}, "3 channels"),
        (
            {},
            {"observation.images.top": _image(3, 124), "observation.images.goal": _image(3, 124)},
            "divisible",
        ),
        (
            {"se2_augmentation": True},
            {"observation.images.top": _image(3, SIZE, 64), "observation.images.goal": _image(3, SIZE, 64)},
            "square",
        ),
        (
            {"crop_size": 32},
            {"observation.images.top": _image(3, 16, 16), "observation.images.goal": _image(3, 16, 16)},
            "exceeds",
        ),
        (
            {"keypoint_source": "ground_truth"},
            {"observation.environment_state": None},
            "needs 'observation.environment_state'",
        ),
    ],
)
def test_image_features_the_model_cannot_use_are_refused(kwargs, features, message):
    cfg = small_config(**kwargs)
    for key, feature in features.items():
        if feature is None:
            del cfg.input_features[key]
        else:
            cfg.input_features[key] = feature
    with pytest.raises(ValueError, match=message):
        cfg.validate_features()
    small_config(**kwargs).validate_features()  # the same settings on the usual images: accepted


def test_delta_indices_follow_the_keypoint_mode():
    assert small_config().observation_delta_indices == [0, 1]
    assert small_config(use_graph=False).observation_delta_indices is None
    assert small_config(keypoint_source="ground_truth").observation_delta_indices is None


def test_a_jointly_trained_detector_gets_its_own_learning_rate():
    policy = GraphTransporterPolicy(small_config(detector_lr=2e-3))
    groups = policy.get_optim_params()
    optimizer = policy.config.get_optimizer_preset().build(groups)
    assert [g["lr"] for g in optimizer.param_groups] == [policy.config.optimizer_lr, 2e-3]
    detector_ids = {id(p) for p in policy.detector.parameters()}
    assert {id(p) for p in optimizer.param_groups[1]["params"]} == detector_ids
    assert not detector_ids & {id(p) for p in optimizer.param_groups[0]["params"]}
    assert sum(len(g["params"]) for g in groups) == len(list(policy.parameters()))
    frozen = GraphTransporterPolicy(small_config(train_detector=False)).get_optim_params()
    assert len(frozen) == 1
    assert len(GraphTransporterPolicy(small_config(use_graph=False)).get_optim_params()) == 1


def test_pixel_table_round_trip():
    rc = torch.tensor([[0, 0], [SIZE - 1, SIZE - 1], [10, 70]])
    assert torch.equal(table_to_pixel_index(pixel_index_to_table(rc), SIZE, SIZE), rc)
    # a pixel's point is its centre: half a pixel (0.48 m / 128 / 2) in from the workspace corner
    lo, hi = camera.WORKSPACE_BOUNDS[:, 0], camera.WORKSPACE_BOUNDS[:, 1]
    corner = pixel_index_to_table(torch.tensor([[0, 0]]))[0].double()
    assert torch.allclose(corner, torch.tensor(lo + 0.48 / 128 / 2), atol=1e-6)
    # points on or past the far edge belong to the last pixel, not outside the image
    edge = torch.tensor([[hi[0], hi[1]], [hi[0] + 0.1, lo[1] - 0.1]], dtype=torch.float32)
    assert table_to_pixel_index(edge, SIZE, SIZE).tolist() == [[SIZE - 1, SIZE - 1], [SIZE - 1, 0]]


def _batch(n: int, two_steps: bool = False) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    shape = (n, 2, 3, SIZE, SIZE) if two_steps else (n, 3, SIZE, SIZE)
    lo, hi = camera.WORKSPACE_BOUNDS[:, 0], camera.WORKSPACE_BOUNDS[:, 1]
    xy = torch.rand(n, 4, generator=g, dtype=torch.float64)
    action = torch.stack(
        [
            lo[0] + xy[:, 0] * (hi[0] - lo[0]),
            lo[1] + xy[:, 1] * (hi[1] - lo[1]),
            lo[0] + xy[:, 2] * (hi[0] - lo[0]),
            lo[1] + xy[:, 3] * (hi[1] - lo[1]),
        ],
        dim=1,
    ).float()
    batch = {
        "observation.images.top": torch.rand(shape, generator=g),
        "observation.images.goal": torch.rand(shape, generator=g),
        "observation.environment_state": torch.zeros(n, ENV_STATE_DIM),
        "action": action,
    }
    if two_steps:
        batch["observation.images.top_is_pad"] = torch.tensor([[False, i == 0] for i in range(n)])
    return batch


@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("use_graph", [True, False])
def test_forward_and_select_action_shapes(n, use_graph):
    torch.manual_seed(0)
    policy = GraphTransporterPolicy(small_config(use_graph=use_graph))
    loss, info = policy.forward(_batch(n, two_steps=use_graph))
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()
    assert ("keypoint_loss" in info) == use_graph
    action = policy.select_action(_batch(n))
    assert action.shape == (n, 4)
    lo, hi = camera.WORKSPACE_BOUNDS[:, 0], camera.WORKSPACE_BOUNDS[:, 1]
    assert torch.all(action[:, 0::2] >= lo[0]) and torch.all(action[:, 0::2] <= hi[0])
    assert torch.all(action[:, 1::2] >= lo[1]) and torch.all(action[:, 1::2] <= hi[1])


def test_keypoint_loss_is_weighted_and_left_out_where_the_next_frame_is_padding():
    """A detector learned with the policy: its loss joins the pick and place losses at
    ``keypoint_loss_weight``, measured on the samples whose next frame is real (sample 0's is
    padding here); with none real it is zero."""
    torch.manual_seed(0)
    policy = GraphTransporterPolicy(small_config(keypoint_loss_weight=0.5, se2_augmentation=False))
    batch = _batch(3, two_steps=True)
    loss, info = policy.forward(batch)
    assert loss.item() == pytest.approx(info["pick_loss"] + info["place_loss"] + 0.5 * info["keypoint_loss"])
    top = batch["observation.images.top"]
    with torch.no_grad():
        real = policy.detector.reconstruction_loss(top[1:, 0].contiguous(), top[1:, 1].contiguous())
    assert info["keypoint_loss"] == pytest.approx(real.item(), rel=1e-5)
    batch["observation.images.top_is_pad"][:, 1] = True
    assert policy.forward(batch)[1]["keypoint_loss"] == 0.0


def test_pick_relative_graph_policy_trains_and_round_trips(tmp_path):
    torch.manual_seed(0)
    policy = GraphTransporterPolicy(small_config(pick_relative_graph=True, knn=3))
    assert policy.net.encoder_t.vertex_features == 4
    assert policy.net.encoder_t.gcn.k_neighbors == 3
    loss, _ = policy.forward(_batch(2, two_steps=True))
    loss.backward()
    assert policy.net.encoder_g.dense.weight.grad.abs().sum() > 0
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = GraphTransporterPolicy.from_pretrained(tmp_path / "ckpt")
    assert loaded.config.pick_relative_graph and loaded.config.knn == 3
    assert torch.equal(policy.select_action(_batch(2)), loaded.select_action(_batch(2)))


def test_mask_ablation_reaches_the_net_and_round_trips(tmp_path):
    torch.manual_seed(0)
    policy = GraphTransporterPolicy(small_config(keypoint_masks=False))
    assert policy.net.use_graph and not policy.net.use_masks
    loss, _ = policy.forward(_batch(2, two_steps=True))
    loss.backward()
    assert policy.net.encoder_g.dense.weight.grad.abs().sum() > 0  # the graph still learns
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = GraphTransporterPolicy.from_pretrained(tmp_path / "ckpt")
    assert loaded.config.keypoint_masks is False and not loaded.net.use_masks
    assert GraphTransporterPolicy(small_config()).net.use_masks  # the paper's masks by default


def _untrained_policy_and_inputs():
    """A seeded untrained graph policy in eval mode, a batch of 3 and the net's inputs for it."""
    torch.manual_seed(0)
    policy = GraphTransporterPolicy(small_config())
    policy.eval()
    batch = _batch(3)
    current, goal, _, _ = policy._images(batch)
    return policy, batch, current, goal, *policy.keypoints(batch)


def test_inference_masks_change_only_acting_and_apply_to_a_loaded_policy(tmp_path):
    policy, batch, current, goal, kp_current, kp_goal = _untrained_policy_and_inputs()
    size = current.shape[-2]

    def acted(pick_mask, place_mask):
        pick_rc, place_rc, _, _ = policy.net.predict(
            current, goal, kp_current, kp_goal, pick_mask, place_mask
        )
        return torch.cat([pixel_index_to_table(pick_rc, size), pixel_index_to_table(place_rc, size)], -1)

    assert torch.equal(policy.select_action(batch), acted(True, True))
    assert not torch.equal(acted(True, True), acted(False, False))  # the masks matter on this batch
    loss_before, _ = policy.forward(_batch(3, two_steps=True))
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = GraphTransporterPolicy.from_pretrained(tmp_path / "ckpt")
    loaded.eval()
    for setting, masks in {"pick_only": (True, False), "none": (False, False)}.items():
        loaded.config.inference_masks = setting  # read at every call, as evaluate sets it
        assert torch.equal(loaded.select_action(batch), acted(*masks))
        _, place_p, _, _ = loaded.heatmaps(batch)
        assert place_p.shape == (3, size, size)
    # training always uses the masks it was built with
    loss_after, _ = loaded.forward(_batch(3, two_steps=True))
    assert torch.allclose(loss_before, loss_after)
    # the setting is saved with a checkpoint
    policy.config.inference_masks = "none"
    policy.save_pretrained(tmp_path / "none")
    assert GraphTransporterPolicy.from_pretrained(tmp_path / "none").config.inference_masks == "none"


def test_test_time_augmentation_averages_views_and_applies_to_a_loaded_policy(tmp_path):
    policy, batch, current, goal, kp_current, kp_goal = _untrained_policy_and_inputs()
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = GraphTransporterPolicy.from_pretrained(tmp_path / "ckpt")
    loaded.eval()
    plain = loaded.select_action(batch)
    assert loaded.config.test_time_augmentation == "none"
    loaded.config.test_time_augmentation = "dihedral"  # read at every call, as evaluate sets it
    pick_rc, place_rc, _, _ = policy.net.predict(
        current, goal, kp_current, kp_goal, symmetries=SYMMETRIES["dihedral"]
    )
    size = current.shape[-2]
    expected = torch.cat([pixel_index_to_table(pick_rc, size), pixel_index_to_table(place_rc, size)], -1)
    assert torch.equal(loaded.select_action(batch), expected)
    assert not torch.equal(expected, plain)  # an untrained net is far from equivariant
    pick_p, place_p, _, _ = loaded.heatmaps(batch)
    assert torch.allclose(pick_p.flatten(1).sum(1), torch.ones(3), atol=1e-4)
    loaded.config.test_time_augmentation = "sideways"
    with pytest.raises(ValueError, match="test_time_augmentation must be one of"):
        loaded.select_action(batch)


def _rendered_batch(bead_colors: str = "uniform") -> dict[str, torch.Tensor]:
    """One rope and one ring observation of the env as a policy batch (real object pixels)."""
    import gymnasium as gym

    obs = []
    for task, seed in (("Rope-v0", 5), ("RopeRing-v0", 6)):
        env = gym.make(f"gym_deformable/{task}", disable_env_checker=True, bead_colors=bead_colors)
        obs.append(env.reset(seed=seed)[0])
        env.close()

    def images(key):
        return torch.stack([torch.from_numpy(o["pixels"][key]).permute(2, 0, 1).float() / 255 for o in obs])

    return {
        "observation.images.top": images("top"),
        "observation.images.goal": images("goal"),
        "observation.environment_state": torch.stack(
            [torch.from_numpy(o["environment_state"]).float() for o in obs]
        ),
    }


def _saved_and_loaded(policy: GraphTransporterPolicy, tmp_path) -> GraphTransporterPolicy:
    """The policy through save_pretrained / from_pretrained, in eval mode."""
    policy.save_pretrained(tmp_path / "ckpt")
    return GraphTransporterPolicy.from_pretrained(tmp_path / "ckpt").eval()


def test_chain_place_source_keeps_the_pick_and_carries_it_along_the_object(tmp_path):
    from lerobot_graph_transporter.model.chain import chain_place

    torch.manual_seed(0)
    policy = GraphTransporterPolicy(small_config())
    policy.eval()
    batch = _rendered_batch()
    by_model = policy.select_action(batch)
    loaded = _saved_and_loaded(policy, tmp_path)
    assert loaded.config.place_source == "model"
    loaded.config.place_source = "chain"  # read at every call, as evaluate sets it
    by_chain = loaded.select_action(batch)
    assert torch.equal(by_chain[:, :2], by_model[:, :2])  # the pick is the model's
    assert not torch.allclose(by_chain[:, 2:], by_model[:, 2:])
    for i, closed in enumerate((False, True)):
        pick_rc = table_to_pixel_index(by_model[i : i + 1, :2], SIZE, SIZE)[0].numpy()
        expected = chain_place(
            batch["observation.images.top"][i].permute(1, 2, 0).numpy(),
            batch["observation.images.goal"][i].permute(1, 2, 0).numpy(),
            pick_rc,
            closed=closed,
            count=24 if not closed else 32,
        )
        place_rc = table_to_pixel_index(by_chain[i : i + 1, 2:], SIZE, SIZE)[0].numpy()
        assert (place_rc == np.floor(expected)).all()
    del batch["observation.environment_state"]
    with pytest.raises(KeyError, match="object's kind"):
        loaded.select_action(batch)
    loaded.config.place_source = "keypoints"
    with pytest.raises(ValueError, match="place_source must be one of"):
        loaded.select_action(_rendered_batch())


def test_chain_pick_prior_weights_the_pick_map_by_the_distance_to_go(tmp_path):
    from lerobot_graph_transporter.model.chain import displacement_map

    torch.manual_seed(0)
    policy = GraphTransporterPolicy(small_config())
    policy.eval()
    batch = _rendered_batch()
    pick_p, _, _, _ = policy.heatmaps(batch)
    loaded = _saved_and_loaded(policy, tmp_path)
    assert loaded.config.pick_prior == "none"
    loaded.config.pick_prior = "chain"  # read at every call, as evaluate sets it
    action = loaded.select_action(batch)
    weighted_p, _, pick_rc, _ = loaded.heatmaps(batch)
    for i, closed in enumerate((False, True)):
        weight = displacement_map(
            batch["observation.images.top"][i].permute(1, 2, 0).numpy(),
            batch["observation.images.goal"][i].permute(1, 2, 0).numpy(),
            closed=closed,
            count=24 if not closed else 32,
        )
        expected = np.unravel_index(np.argmax(pick_p[i].numpy() * weight), weight.shape)
        assert tuple(pick_rc[i].tolist()) == expected and weight[expected] > 0  # on the object
        assert np.argmax(pick_p[i].numpy()) != np.argmax(weighted_p[i].numpy())  # it moved
        rc = table_to_pixel_index(action[i : i + 1, :2], SIZE, SIZE)[0]
        assert torch.equal(rc, pick_rc[i])
    loaded.config.pick_prior = "oracle"
    with pytest.raises(ValueError, match="pick_prior must be one of"):
        loaded.select_action(batch)


def test_chain_links_reach_the_chains_of_every_chain_setting(tmp_path, monkeypatch):
    import lerobot_graph_transporter.modeling_graph_transporter as modeling

    seen = []

    def recording(name):
        original = getattr(modeling, name)

        def wrapper(*args, **kwargs):
            seen.append((name, kwargs.get("links")))
            return original(*args, **kwargs)

        return wrapper

    for name in ("image_transfer", "fraction_maps"):
        monkeypatch.setattr(modeling, name, recording(name))
    torch.manual_seed(0)
    loaded = _saved_and_loaded(GraphTransporterPolicy(small_config(chain_channels=True)), tmp_path)
    loaded.eval()
    batch = _rendered_batch()
    loaded.config.place_source, loaded.config.pick_prior = "chain", "chain"
    loaded.select_action(batch)
    assert sorted(set(seen)) == [("fraction_maps", "straight"), ("image_transfer", "straight")]
    seen.clear()
    loaded.config.chain_links = "on_object"  # read at every call, as evaluate sets it
    loaded.select_action(batch)
    assert sorted(set(seen)) == [("fraction_maps", "on_object"), ("image_transfer", "on_object")]
    loaded.config.chain_links = "geodesic"
    with pytest.raises(ValueError, match="chain_links must be one of"):
        loaded.select_action(batch)


def test_hue_links_read_marked_beads_for_every_chain_setting_and_refuse_one_colour(tmp_path):
    """``chain_links="hue"`` on a model of ``bead_colors="hue"`` images: the place is the pick's
    target by colour (``HueTransfer``), the pick prior its distance to go, the chain channels a
    phase shared by a current pixel and the goal pixel it belongs at; one-colour images are refused."""
    from lerobot_graph_transporter.model.chain import HueTransfer, displacement_map, fraction_maps

    torch.manual_seed(0)
    loaded = _saved_and_loaded(GraphTransporterPolicy(small_config()), tmp_path)
    batch = _rendered_batch("hue")
    loaded.config.place_source, loaded.config.pick_prior, loaded.config.chain_links = "chain", "chain", "hue"
    action = loaded.select_action(batch)
    for i, (closed, count) in enumerate(((False, 24), (True, 32))):
        current, goal = (
            batch[f"observation.images.{k}"][i].permute(1, 2, 0).numpy() for k in ("top", "goal")
        )
        transfer = HueTransfer(current, goal, closed, count)
        pick_rc = table_to_pixel_index(action[i : i + 1, :2], SIZE, SIZE)[0].numpy()
        place_rc = table_to_pixel_index(action[i : i + 1, 2:], SIZE, SIZE)[0].numpy()
        assert (place_rc == np.floor(transfer.place(pick_rc))).all()
        weight = displacement_map(current, goal, closed, count, links="hue")
        assert weight[tuple(pick_rc)] > 0 and np.allclose(
            weight, displacement_map(current, goal, closed, count, transfer)
        )
        # a goal that is the current image: every pixel's target is its own bead, and both
        # images' channels agree pixel by pixel
        maps = fraction_maps(current, current, closed, count, links="hue")
        on = np.abs(maps[:2]).sum(axis=0) > 0
        assert on.sum() > 20 and np.allclose(maps[:2][:, on], maps[2:][:, on])
        assert np.isclose(HueTransfer(current, current, closed, count).shift, 0.0)
    with pytest.raises(ValueError, match="bead-colors hue"):
        loaded.select_action(_rendered_batch())


def test_chain_channels_train_and_warm_start_from_a_checkpoint_without_them(tmp_path):
    torch.manual_seed(0)
    plain = GraphTransporterPolicy(small_config())
    plain.eval()
    batch = _rendered_batch()
    plain.save_pretrained(tmp_path / "plain")
    # the same checkpoint, loaded with four more input maps: acts exactly as before
    config = GraphTransporterConfig.from_pretrained(tmp_path / "plain")
    config.chain_channels = True
    widened = GraphTransporterPolicy.from_pretrained(tmp_path / "plain", config=config)
    widened.eval()
    stem = widened.net.pick_fcn.stem[0].weight
    assert stem.shape[1] == 10 and stem[:, 6:].abs().max() == 0
    assert torch.equal(widened.select_action(batch), plain.select_action(batch))
    # the maps reach the nets and are trained through: the new weights move off zero
    widened.train()
    batch["action"] = plain.select_action(batch)
    loss, _ = widened.forward(batch)
    loss.backward()
    assert widened.net.query_fcn.stem[0].weight.grad[:, 6:].abs().sum() > 0
    # a checkpoint that has them round-trips
    widened.save_pretrained(tmp_path / "chain")
    again = GraphTransporterPolicy.from_pretrained(tmp_path / "chain")
    assert again.config.chain_channels and again.net.key_fcn.stem[0].weight.shape[1] == 10
    with pytest.raises(ValueError, match="extra input maps"):
        again.net.feature_maps(batch["observation.images.top"], batch["observation.images.goal"])


def test_offset_ablation_keeps_the_masks_and_drops_the_encoders(tmp_path):
    torch.manual_seed(0)
    policy = GraphTransporterPolicy(small_config(graph_offset=False))
    assert policy.net.use_masks and not policy.net.use_offset
    assert policy.net.encoder_t is None and policy.detector is not None  # keypoints still feed M_t, M_g
    loss, _ = policy.forward(_batch(2, two_steps=True))
    loss.backward()
    assert next(policy.net.pick_fcn.parameters()).grad is not None
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = GraphTransporterPolicy.from_pretrained(tmp_path / "ckpt")
    assert loaded.config.graph_offset is False and loaded.net.encoder_t is None
    assert torch.equal(policy.select_action(_batch(2)), loaded.select_action(_batch(2)))
    assert GraphTransporterPolicy(small_config()).net.use_offset  # the paper's offset by default


def test_shared_graph_encoder_policy_trains_and_round_trips(tmp_path):
    torch.manual_seed(0)
    policy = GraphTransporterPolicy(small_config(shared_graph_encoder=True))
    assert policy.net.shared_encoder and policy.net.encoder_g is None
    loss, _ = policy.forward(_batch(2, two_steps=True))
    loss.backward()
    assert policy.net.encoder_t.dense.weight.grad is not None
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = GraphTransporterPolicy.from_pretrained(tmp_path / "ckpt")
    assert loaded.config.shared_graph_encoder and loaded.net.encoder_g is None
    assert torch.equal(policy.select_action(_batch(2)), loaded.select_action(_batch(2)))
    assert not GraphTransporterPolicy(small_config()).net.shared_encoder  # the paper's two by default


def test_training_is_deterministic_with_a_seed():
    def one_step():
        torch.manual_seed(7)
        policy = GraphTransporterPolicy(small_config())
        opt = torch.optim.Adam(policy.parameters(), lr=1e-3)
        loss, _ = policy.forward(_batch(2, two_steps=True))
        loss.backward()
        opt.step()
        return loss.item(), policy.select_action(_batch(2))

    (l1, a1), (l2, a2) = one_step(), one_step()
    assert l1 == l2 and torch.equal(a1, a2)


def _real_batch(root, n):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(TINY_REPO_ID, root=root)
    items = [ds[i] for i in range(0, min(len(ds), 3 * n), 3)][:n]
    return torch.utils.data.default_collate(items)


def test_overfits_a_handful_of_frames(tiny_dataset):
    """Ground-truth keypoints, 4 real frames: pick and place pixel errors go to ~0."""
    torch.manual_seed(0)
    batch = _real_batch(tiny_dataset, 4)
    policy = GraphTransporterPolicy(small_config(keypoint_source="ground_truth"))
    opt = torch.optim.Adam(policy.parameters(), lr=5e-3)
    _, before = policy.forward(batch)
    for step in range(200):
        loss, _ = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 10 == 9:
            _, info = policy.forward(batch)
            if info["pick_px_error"] <= 1.0 and info["place_px_error"] <= 1.0:
                break
    assert before["pick_px_error"] > 5, before  # there was something to learn
    assert info["pick_px_error"] <= 1.0, info
    assert info["place_px_error"] <= 1.0, info
    # what the fitted model does: the oracle's own pick and place, each on its pixel
    policy.eval()
    policy.reset()
    with torch.no_grad():
        acted = policy.select_action(batch)
    for points in (slice(0, 2), slice(2, 4)):
        mine = table_to_pixel_index(acted[:, points], SIZE, SIZE)
        oracle = table_to_pixel_index(batch["action"][:, points], SIZE, SIZE)
        assert (mine - oracle).abs().max() <= 1, (points, mine, oracle)


def test_se2_augmentation_moves_labels_with_the_beads_and_only_in_training(tiny_dataset):
    from gym_deformable.state import MAX_BEADS

    from lerobot_graph_transporter.model.keypoints import keypoints_to_pixels
    from lerobot_graph_transporter.modeling_graph_transporter import ground_truth_keypoints

    torch.manual_seed(0)
    batch = _real_batch(tiny_dataset, 4)
    policy = GraphTransporterPolicy(small_config(se2_augmentation=True, keypoint_source="ground_truth"))
    # the oracle picks a bead: after the transform the pick label still lies on one
    pick_rc = table_to_pixel_index(batch["action"][:, :2], SIZE, SIZE)
    place_rc = table_to_pixel_index(batch["action"][:, 2:], SIZE, SIZE)
    augment = policy._augmentation(batch, pick_rc, place_rc, SIZE, SIZE)
    assert not torch.allclose(augment.rotation, torch.eye(2).expand(4, 2, 2))
    beads, _ = ground_truth_keypoints(batch["observation.environment_state"], MAX_BEADS, SIZE, SIZE)

    def nearest_bead(rc, bead_points):
        offsets = keypoints_to_pixels(bead_points, SIZE, SIZE) - (rc[:, None].float() + 0.5)
        return offsets.norm(dim=-1).min(1).values

    before = nearest_bead(pick_rc, beads)
    after = nearest_bead(augment.pixels(pick_rc, SIZE, SIZE), augment.points(beads))
    assert (after - before).abs().max() <= 1.0, (before, after)

    def loss() -> float:
        return policy.forward(batch)[0].item()

    policy.train()
    first, second = loss(), loss()
    assert first != second  # a new draw at every training step
    policy.augmentation_stream[1] -= 1
    torch.manual_seed(5)
    assert loss() == second  # the policy's own stream decides, not torch's global RNG
    policy.eval()  # no augmentation outside training
    assert loss() == loss()


@pytest.mark.parametrize(
    "settings",
    [dict(se2_augmentation=True), dict(place_source="chain", pick_prior="chain", chain_links="on_object")],
)
def test_mixed_precision_trains_and_acts_as_lerobot_applies_it(tiny_dataset, settings):
    """``--policy.use_amp=true``: lerobot-train and lerobot-eval run the policy under
    ``torch.autocast`` (bfloat16 on CPU). The loss is the float32 one to within bfloat16's
    rounding, the gradients are finite, and the actions stay float32: the env gets them through
    numpy, which has no bfloat16."""
    import copy

    torch.manual_seed(0)
    policy = GraphTransporterPolicy(small_config(**settings))
    twin = copy.deepcopy(policy)  # the same weights and augmentation stream
    batch = _real_batch(tiny_dataset, 2)
    full, _ = policy.forward(batch)
    with torch.autocast("cpu"):
        mixed, _ = twin.forward(batch)
    assert mixed.dtype == torch.float32 and torch.isfinite(mixed)
    assert abs(mixed.item() - full.item()) <= 0.01 * abs(full.item()), (mixed, full)
    mixed.backward()
    grads = [p.grad for p in twin.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    twin.eval()
    with torch.no_grad(), torch.autocast("cpu"):
        action = twin.select_action(batch)
    assert action.dtype == torch.float32 and action.shape == (2, 4)
    lo, hi = camera.WORKSPACE_BOUNDS[:, 0], camera.WORKSPACE_BOUNDS[:, 1]
    assert torch.all(action[:, 0::2] >= lo[0]) and torch.all(action[:, 0::2] <= hi[0])
    assert torch.all(action[:, 1::2] >= lo[1]) and torch.all(action[:, 1::2] <= hi[1])


def test_save_and_load_give_identical_actions(tmp_path, tiny_dataset):
    torch.manual_seed(0)
    policy = GraphTransporterPolicy(small_config())
    policy.save_pretrained(tmp_path / "ckpt")
    assert (tmp_path / "ckpt" / "model.safetensors").exists()
    loaded = GraphTransporterPolicy.from_pretrained(tmp_path / "ckpt")
    batch = _real_batch(tiny_dataset, 2)
    assert torch.equal(policy.select_action(batch), loaded.select_action(batch))
    assert loaded.config.fcn_width == 8 and loaded.config.use_graph


def test_loading_a_checkpoint_reads_lerobots_config_and_leaves_no_temp_file(tmp_path, monkeypatch):
    """LeRobot's config loader leaves a tmp*.json in the temp folder at every load; ours reads the
    same config (one with non-default fields, nested features included) and leaves nothing."""
    import tempfile

    from lerobot.configs.policies import PreTrainedConfig

    cfg = small_config(use_graph=False, knn=3, pick_prior="chain", optimizer_lr=5e-4)
    GraphTransporterPolicy(cfg).save_pretrained(tmp_path / "ckpt")
    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    loaded = GraphTransporterPolicy.from_pretrained(tmp_path / "ckpt").config
    assert GraphTransporterConfig.from_pretrained(str(tmp_path / "ckpt")) == cfg
    assert sorted(temp.iterdir()) == []
    assert loaded == cfg == PreTrainedConfig.from_pretrained(tmp_path / "ckpt")
    assert len(list(temp.iterdir())) == 1  # the check sees a leak: LeRobot's loader leaves one


def test_a_checkpoint_loads_onto_the_device_asked_not_its_training_one(trained, tmp_path, monkeypatch):
    """Trained on cuda:1, loaded where that GPU is absent: LeRobot's config check passes any CUDA
    device while one GPU exists (faked here), so the weights must never be sent there."""
    import json
    import shutil

    import lerobot.configs.policies

    from lerobot_graph_transporter.evaluation.imitation import load_policy

    shutil.copytree(trained / "checkpoints" / "last" / "pretrained_model", tmp_path / "ckpt")
    config_file = tmp_path / "ckpt" / "config.json"
    config_file.write_text(json.dumps({**json.loads(config_file.read_text()), "device": "cuda:1"}))
    monkeypatch.setattr(lerobot.configs.policies, "is_torch_device_available", lambda device: True)
    policy, preprocessor, _ = load_policy(tmp_path / "ckpt", device="cpu")
    assert policy.config.device == "cpu"
    assert {p.device.type for p in policy.parameters()} == {"cpu"}


@pytest.mark.parametrize("name", ["graph_transporter", "graph_transporter_pretrained_detector", "baseline"])
def test_ready_configs_hold_valid_policy_settings(name):
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "configs" / f"{name}.json"
    policy = json.loads(path.read_text())["policy"]
    assert policy.pop("type") == "graph_transporter"
    cfg = small_config(**{k: v for k, v in policy.items() if k not in ("fcn_width", "crop_size")})
    assert cfg.use_graph == (name != "baseline")
    if name == "graph_transporter_pretrained_detector":
        assert not cfg.train_detector and cfg.observation_delta_indices is None


def test_place_kernel_diagnosis_splits_the_place_map_exactly():
    from conftest import load_script

    from lerobot_graph_transporter.model.transporter import argmax_rc

    diagnose = load_script("diagnose_place_kernel")
    torch.manual_seed(0)
    policy = GraphTransporterPolicy(small_config()).eval()
    with torch.no_grad():  # a nonzero, frame-dependent graph offset (the dense layers start at zero)
        for encoder in (policy.net.encoder_t, policy.net.encoder_g):
            encoder.dense.weight.normal_(0, 0.1)
    batch = _batch(3)
    with torch.no_grad():
        parts, kept = diagnose.frame_parts(policy, batch)
        offset = kept["offset"]
        current, goal, _, _ = policy._images(batch)
        kp_current, kp_goal = policy._keypoints(batch, current, goal)
        pick_rc = table_to_pixel_index(batch["action"][:, :2], SIZE, SIZE)
        place_rc = table_to_pixel_index(batch["action"][:, 2:], SIZE, SIZE)
        _, place = policy.net(current, goal, kp_current, kp_goal, pick_rc)
        # the whole-kernel error is the model's own; the offset's mean over one frame is itself
        expected = (argmax_rc(place) - place_rc).float().norm(dim=-1).numpy()
        assert parts["place_err"] == pytest.approx(expected)
        assert (parts["offset_norm"] > 0).all()
        same = diagnose.mean_offset_parts(kept, offset)
        assert same["offset_varying_norm"] == pytest.approx([0, 0, 0], abs=1e-5)
        assert same["place_err_mean_offset"] == pytest.approx(expected)
        mean = offset.mean(dim=0, keepdim=True).expand_as(offset)
        varied = diagnose.mean_offset_parts(kept, mean)
        assert (varied["offset_varying_norm"] > 0).all()


def test_the_pipelines_pass_images_state_and_actions_through_whatever_the_dataset_stats():
    """The model reads [0, 1] images and acts in metres, converting through the camera itself:
    given a dataset's statistics, as lerobot-train gives them, the preprocessor must normalise
    nothing and the postprocessor unnormalise nothing, or the actions would leave in other units."""
    from lerobot_graph_transporter.processor_graph_transporter import (
        make_graph_transporter_pre_post_processors,
    )

    def stats(shape: tuple[int, ...]) -> dict[str, torch.Tensor]:
        return {
            "mean": torch.full(shape, 0.5),
            "std": torch.full(shape, 0.2),
            "min": torch.full(shape, 0.1),
            "max": torch.full(shape, 0.9),
        }

    dataset_stats = {
        "observation.images.top": stats((3, 1, 1)),
        "observation.images.goal": stats((3, 1, 1)),
        "observation.environment_state": stats((ENV_STATE_DIM,)),
        "action": stats((4,)),
    }
    pre, post = make_graph_transporter_pre_post_processors(small_config(), dataset_stats)
    generator = torch.Generator().manual_seed(0)
    batch = {
        "observation.images.top": torch.rand(1, 3, SIZE, SIZE, generator=generator),
        "observation.images.goal": torch.rand(1, 3, SIZE, SIZE, generator=generator),
        "observation.environment_state": torch.rand(1, ENV_STATE_DIM, generator=generator),
        "action": torch.tensor([[0.05, -0.10, 0.12, 0.03]]),
    }
    processed = pre(dict(batch))
    for key, value in batch.items():
        assert torch.equal(processed[key], value), key
    assert torch.equal(post(batch["action"].clone()), batch["action"])
