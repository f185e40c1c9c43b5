"""Settings a trained checkpoint can act with other than its own, in one place.

The same weights are measured, rolled out and served under several inference settings (the
masks kept, test-time augmentation, the place and pick rules of ``model.chain``); each setting
is a ``GraphTransporterConfig`` field, so a loaded checkpoint takes it by assignment. Every
command that loads a checkpoint takes the same ``--policy.<name>`` flags and passes one
``InferenceOverrides`` on, instead of each listing the settings by hand. This module does not
import lerobot at import time, so argument parsing and plan checks stay fast.
"""

from __future__ import annotations

import argparse
from collections.abc import Collection
from dataclasses import asdict, dataclass, fields

from lerobot_graph_transporter.model.chain import CHAIN_LINKS

__all__ = [
    "INFERENCE_SETTINGS",
    "InferenceOverrides",
    "add_inference_arguments",
    "labelled_overrides",
    "parse_settings",
]

INFERENCE_MASKS = ("as_trained", "pick_only", "none")
TEST_TIME_AUGMENTATIONS = ("none", "rotations", "dihedral")
"""The keys of ``model.symmetry.SYMMETRIES``, spelled out so that parsing needs no torch."""
PLACE_SOURCES = ("model", "chain")
PICK_PRIORS = ("none", "chain")
INFERENCE_SETTINGS: dict[str, tuple[str, ...]] = {
    "inference_masks": INFERENCE_MASKS,
    "test_time_augmentation": TEST_TIME_AUGMENTATIONS,
    "place_source": PLACE_SOURCES,
    "pick_prior": PICK_PRIORS,
    "chain_links": CHAIN_LINKS,
}
"""The ``GraphTransporterConfig`` fields a loaded checkpoint may act with other than its own, with
their allowed values (the config checks its fields against these)."""


def parse_settings(text: str, skip_empty: bool = False) -> dict[str, str]:
    """``"name=value,name=value"`` -> ``{name: value}``, the settings format of every command
    (``--policy.`` before a name allowed); a part that is not ``name=value`` or a name given twice
    is a clear error. ``skip_empty`` passes over empty parts (``"a=b, ,"``) instead."""
    values: dict[str, str] = {}
    for part in (p.strip() for p in text.split(",")):
        if skip_empty and not part:
            continue
        name, sep, value = part.partition("=")
        name = name.strip().removeprefix("--").removeprefix("policy.")
        if not sep or not value.strip():
            raise ValueError(f"{part!r} in {text!r} is not name=value")
        if name in values:
            raise ValueError(f"{name} given twice in {text!r}")
        values[name] = value.strip()
    return values


# Per setting: the label of its own output files (another setting is another measurement) and
# the help of its ``--policy.<name>`` flag.
_LABELS = {
    "inference_masks": "masks",
    "test_time_augmentation": "tta",
    "place_source": "place",
    "pick_prior": "pick_prior",
    "chain_links": "links",
}
_HELP = {
    "inference_masks": "masks the trained model applies when it acts; pick_only leaves the goal mask M_g "
    "out, none both (docs/benchmarks.md section 3)",
    "test_time_augmentation": "average the pick and place maps over the images turned by quarter turns "
    "(rotations, 4 forward passes per action) and also mirrored (dihedral, 8)",
    "place_source": "where the place comes from: the model's place map (model) or the pick carried along "
    "the object from the current to the goal image (chain; not in the paper, docs/benchmarks.md section 3)",
    "pick_prior": "weight the pick map before its argmax: none, or chain (each object pixel's distance to "
    "its target along the object, the oracle's pick rule; not in the paper, docs/benchmarks.md section 3)",
    "chain_links": "how the chains of place_source / pick_prior chain join an image's object points: "
    "straight (shortest by straight distances), on_object (links across the table cost more, so a "
    "bunched rope is followed along itself), or hue (each point's place read from its colour; for a "
    "model trained on generate --bead-colors hue data; docs/benchmarks.md section 3)",
}


@dataclass(frozen=True)
class InferenceOverrides:
    """Values that replace a checkpoint's own inference settings; None keeps the checkpoint's.
    The fields are ``GraphTransporterConfig``'s of the same names (their docs say what each does);
    values are checked on construction, whether the model has what a value needs when applied."""

    inference_masks: str | None = None
    test_time_augmentation: str | None = None
    place_source: str | None = None
    pick_prior: str | None = None
    chain_links: str | None = None

    def __post_init__(self) -> None:
        given = self.given()
        if not given:
            return
        for name, value in given.items():
            if value not in INFERENCE_SETTINGS[name]:
                raise ValueError(f"--policy.{name} must be one of {INFERENCE_SETTINGS[name]}, got {value!r}")

    def given(self) -> dict[str, str]:
        """The settings that replace the checkpoint's, by field name."""
        return {name: value for name, value in asdict(self).items() if value is not None}

    def suffix(self) -> str:
        """File-name suffix of a measurement under these settings (``""`` for the checkpoint's own)."""
        return "".join(f"_{_LABELS[name]}_{value}" for name, value in self.given().items())

    def describe(self) -> str:
        """``"name=value, ..."`` of the given settings, for progress lines."""
        return ", ".join(f"{name}={value}" for name, value in self.given().items())

    def apply(self, config) -> None:
        """Set the given values on a loaded ``GraphTransporterConfig`` and check each against the
        model (e.g. masks it was not trained with)."""
        for name, value in self.given().items():
            setattr(config, name, value)
            getattr(config, f"validate_{name}")()

    @classmethod
    def parse(cls, text: str) -> InferenceOverrides:
        """From ``"name=value,name=value"`` (``--policy.`` before a name is allowed), e.g.
        ``"place_source=chain,pick_prior=chain"``; a clear error names what is wrong."""
        names = [f.name for f in fields(cls)]
        values = parse_settings(text)
        for name in values:
            if name not in names:
                raise ValueError(f"unknown inference setting {name!r} in {text!r}; choose from {names}")
        return cls(**values)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> InferenceOverrides:
        """From the attributes ``add_inference_arguments`` adds."""
        return cls(**{f.name: getattr(args, f.name) for f in fields(cls)})


def labelled_overrides(
    text: str, what: str = "LABEL", labels: Collection[str] | None = None
) -> tuple[str, InferenceOverrides]:
    """``LABEL:name=value,...`` -> (label, ``InferenceOverrides``), as an argparse ``type``: the
    settings one run of several acts with (``reproduce --rows MODEL:...``,
    ``compare_imitation.py --settings LABEL:...``). ``labels``, where given, are the only labels
    allowed; ``what`` names the label in the error."""
    label, sep, settings = text.partition(":")
    if not sep or not label or (labels is not None and label not in labels):
        allowed = f" with {what} one of {', '.join(labels)}" if labels is not None else ""
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}:name=value,...{allowed}")
    try:
        return label, InferenceOverrides.parse(settings)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from err


def add_inference_arguments(parser: argparse.ArgumentParser, condition: str = "") -> None:
    """``--policy.<name>`` for each setting (default: the checkpoint's own); ``condition`` opens
    each help text (e.g. ``"with --policy.path: "``)."""
    for f in fields(InferenceOverrides):
        parser.add_argument(
            f"--policy.{f.name}",
            dest=f.name,
            default=None,
            choices=INFERENCE_SETTINGS[f.name],
            help=f"{condition}{_HELP[f.name]}; default: the checkpoint's setting",
        )
