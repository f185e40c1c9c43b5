from __future__ import annotations

import argparse
from dataclasses import fields

import pytest
from test_policy import small_config

from lerobot_graph_transporter.configuration_graph_transporter import INFERENCE_SETTINGS
from lerobot_graph_transporter.inference_overrides import InferenceOverrides, add_inference_arguments


def test_every_setting_is_a_config_field_with_its_allowed_values():
    names = [f.name for f in fields(InferenceOverrides)]
    assert names == list(INFERENCE_SETTINGS)
    config = small_config()
    for name, allowed in INFERENCE_SETTINGS.items():
        assert getattr(config, name) in allowed  # the config's default is one of them


def test_the_spelled_out_choices_are_those_the_model_implements():
    from lerobot_graph_transporter.model.symmetry import SYMMETRIES

    assert INFERENCE_SETTINGS["test_time_augmentation"] == tuple(SYMMETRIES)


def test_suffix_names_each_given_setting_as_the_recorded_evaluations_do():
    assert InferenceOverrides().suffix() == "" and InferenceOverrides().given() == {}
    both = InferenceOverrides(inference_masks="pick_only", place_source="chain", pick_prior="chain")
    # docs/evaluations/*_goal_mask_off_at_inference_place_chain_pick_prior_chain_* came from these
    assert both.suffix() == "_masks_pick_only_place_chain_pick_prior_chain"
    assert InferenceOverrides(test_time_augmentation="dihedral").suffix() == "_tta_dihedral"
    assert InferenceOverrides(chain_links="on_object").suffix() == "_links_on_object"
    assert both.describe() == "inference_masks=pick_only, place_source=chain, pick_prior=chain"
    assert hash(both) == hash(InferenceOverrides(**both.given()))  # a cache key for loaded actors


@pytest.mark.parametrize("name", list(INFERENCE_SETTINGS))
def test_unknown_values_are_refused_by_name(name):
    with pytest.raises(ValueError, match=f"--policy.{name} must be one of"):
        InferenceOverrides(**{name: "octagonal"})


def test_apply_sets_the_values_and_checks_them_against_the_model():
    config = small_config()
    InferenceOverrides(pick_prior="chain", test_time_augmentation="rotations").apply(config)
    assert (config.pick_prior, config.test_time_augmentation) == ("chain", "rotations")
    assert config.place_source == "model"  # not given: the checkpoint's own kept
    baseline = small_config(use_graph=False)
    with pytest.raises(ValueError, match="leaves out masks this model does not have"):
        InferenceOverrides(inference_masks="pick_only").apply(baseline)


def test_arguments_parse_into_overrides_with_the_checkpoint_default():
    parser = argparse.ArgumentParser()
    add_inference_arguments(parser, condition="with --policy.path: ")
    assert InferenceOverrides.from_args(parser.parse_args([])) == InferenceOverrides()
    args = parser.parse_args(["--policy.place_source=chain", "--policy.inference_masks", "none"])
    expected = InferenceOverrides(inference_masks="none", place_source="chain")
    assert InferenceOverrides.from_args(args) == expected
    assert "with --policy.path: " in parser.format_help()
    with pytest.raises(SystemExit):
        parser.parse_args(["--policy.pick_prior=sometimes"])


def test_a_generation_plan_has_a_field_for_every_setting():
    from lerobot_graph_transporter.demonstrations.plan import GenerationPlan

    last = {name: allowed[-1] for name, allowed in INFERENCE_SETTINGS.items()}
    plan = GenerationPlan(behaviour_policy="ckpt", **last)
    assert plan.overrides.given() == last
    assert GenerationPlan.from_json(plan.to_json()) == plan  # saved beside a dataset, read back


def test_parse_reads_name_value_pairs_and_names_what_is_wrong():
    text = "chain_links=on_object, --policy.place_source=chain,policy.pick_prior=chain"
    parsed = InferenceOverrides.parse(text)
    assert parsed == InferenceOverrides(place_source="chain", chain_links="on_object", pick_prior="chain")
    # in field order, whatever the order given: the same settings name the same files
    assert parsed.suffix() == "_place_chain_pick_prior_chain_links_on_object"
    for text, message in (
        ("", "is not name=value"),
        ("place_source", "is not name=value"),
        ("place_source=", "is not name=value"),
        ("place=chain", "unknown inference setting 'place'"),
        ("place_source=chain,place_source=model", "given twice"),
        ("chain_links=curved", "chain_links must be one of"),
    ):
        with pytest.raises(ValueError, match=message):
            InferenceOverrides.parse(text)


def test_labelled_overrides_parse_one_runs_settings_and_refuse_other_labels():
    from lerobot_graph_transporter.inference_overrides import labelled_overrides

    assert labelled_overrides("graph:--policy.inference_masks=pick_only,pick_prior=chain") == (
        "graph",
        InferenceOverrides(inference_masks="pick_only", pick_prior="chain"),
    )
    assert labelled_overrides("baseline:chain_links=hue", "MODEL", ("baseline",))[0] == "baseline"
    with pytest.raises(argparse.ArgumentTypeError, match="not MODEL:name=value,... with MODEL one of a, b"):
        labelled_overrides("c:chain_links=hue", "MODEL", ("a", "b"))
    for bad in ("chain_links=hue", ":chain_links=hue"):
        with pytest.raises(argparse.ArgumentTypeError, match="is not LABEL:name=value"):
            labelled_overrides(bad)
    with pytest.raises(argparse.ArgumentTypeError, match="unknown inference setting 'colour'"):
        labelled_overrides("a:colour=red")
    with pytest.raises(argparse.ArgumentTypeError, match="must be one of"):
        labelled_overrides("a:chain_links=geodesic")
