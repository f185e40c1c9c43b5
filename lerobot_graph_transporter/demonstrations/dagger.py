"""A trained checkpoint acting in the env outside ``lerobot-eval``: for DAgger rollouts
(``graph-transporter generate --policy.path``) and rollout diagnostics.

Imitation from oracle demonstrations only ever shows states the oracle reaches; a trained policy
that misplaces a bead drifts into states it has never seen (the failed rollouts of
docs/benchmarks.md section 3 stall after actions that make the configuration worse). Rolling the
policy out and labelling each visited state with the oracle's action (Ross et al., DAgger) adds
exactly those states to the training data.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lerobot_graph_transporter.inference_overrides import InferenceOverrides


class PolicyActor:
    """obs dict of ``gym_deformable`` -> env action, through LeRobot's observation conversion
    and the checkpoint's own pre- and postprocessor (as ``lerobot-eval`` runs it, batch 1)."""

    def __init__(self, path: str, overrides: InferenceOverrides | None = None, device: str = "cpu") -> None:
        from lerobot_graph_transporter.evaluation.imitation import load_policy

        self.policy, self.preprocessor, self.postprocessor = load_policy(path, device, overrides)

    def reset(self) -> None:
        self.policy.reset()

    def preprocess(self, obs: dict) -> dict:
        """One env observation -> the policy's input batch (batch 1)."""
        from lerobot.envs.utils import preprocess_observation

        batched = {
            k: {kk: vv[None] for kk, vv in v.items()} if isinstance(v, dict) else v[None]
            for k, v in obs.items()
        }
        return self.preprocessor(preprocess_observation(batched))

    def act(self, batch: dict) -> np.ndarray:
        """A preprocessed batch of one -> the env action."""
        import torch

        with torch.no_grad():
            action = self.postprocessor(self.policy.select_action(batch))
        return np.asarray(action[0].cpu(), dtype=np.float32)

    def __call__(self, obs: dict) -> np.ndarray:
        return self.act(self.preprocess(obs))


@dataclass(frozen=True)
class Behaviour:
    """Who acts during a generated episode when it is not the oracle alone (see GenerationPlan)."""

    policy_path: str
    oracle_share: float = 0.0
    overrides: InferenceOverrides = field(default_factory=InferenceOverrides)


_ACTORS: dict[tuple[str, InferenceOverrides], PolicyActor] = {}


def actor_for(behaviour: Behaviour) -> PolicyActor:
    """One loaded checkpoint per process and setting: loading costs seconds, a task far less."""
    key = (behaviour.policy_path, behaviour.overrides)
    if key not in _ACTORS:
        _ACTORS[key] = PolicyActor(behaviour.policy_path, behaviour.overrides)
    return _ACTORS[key]
