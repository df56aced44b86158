"""Trained SB3 models as calt_env Policies, so they run in the same seeded rollouts as the
scripted baselines (calt_env.evaluation.rollout)."""

from __future__ import annotations

import numpy as np
import torch as th
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3.common.vec_env import VecNormalize

from calt_env.task import TaskSpec


class ModelPolicy:
    """A shared per-agent SB3 model (PPO or RecurrentPPO) acting for all B x N agents.

    `normalizer` is the VecNormalize the model was trained behind (its observation
    statistics, frozen), or None. Deterministic actions.
    """

    def __init__(self, model, normalizer: VecNormalize | None = None) -> None:
        self.model, self.normalizer = model, normalizer
        self.recurrent = hasattr(model.policy, "lstm_actor")
        self.spec: TaskSpec | None = None

    def reset(self, spec: TaskSpec, n_envs: int, seed: int | None = None) -> None:
        self.spec, self.n_envs = spec, n_envs
        self._state = None
        self._starts = np.ones(n_envs * spec.n_agents, dtype=bool)

    def reset_envs(self, mask: np.ndarray) -> None:
        self._starts |= np.repeat(np.asarray(mask, dtype=bool), self.spec.n_agents)

    def act(self, obs: np.ndarray) -> np.ndarray:
        flat = obs.reshape(-1, obs.shape[-1])
        if self.normalizer is not None:
            flat = self.normalizer.normalize_obs(flat)
        if self.recurrent:
            action, self._state = self.model.predict(
                flat, state=self._state, episode_start=self._starts, deterministic=True
            )
            self._starts = np.zeros_like(self._starts)
        else:
            action, _ = self.model.predict(flat, deterministic=True)
        return np.asarray(action, dtype=float).reshape(obs.shape[0], obs.shape[1], 3)


def _lstm_fast_path(features, lstm_states, episode_starts, lstm):
    """sb3-contrib's RecurrentActorCriticPolicy._process_sequence, without its per-step loop
    where it is not needed.

    sb3-contrib steps the LSTM one time step at a time (one torch.lstm call and one autograd
    node each) whenever any episode start lies in the batch. Its training minibatches split
    sequences at episode starts, so a start can only be the first element of a sequence,
    and almost every minibatch has one: RecurrentPPO then trained about 60x slower than
    PPO here. A start at position 0 only zeroes the initial state, so one call over the whole
    sequence is the same computation. Starts later in a sequence keep the loop.
    """
    n_seq = lstm_states[0].shape[1]
    starts = episode_starts.reshape((n_seq, -1)).swapaxes(0, 1)  # (length, n_seq)
    if not th.all(starts[1:] == 0.0):
        return None
    keep = (1.0 - starts[0]).view(1, n_seq, 1)
    states = (keep * lstm_states[0], keep * lstm_states[1])
    sequence = features.reshape((n_seq, -1, lstm.input_size)).swapaxes(0, 1)
    output, states = lstm(sequence, states)
    return th.flatten(output.transpose(0, 1), start_dim=0, end_dim=1), states


class FastLstmPolicy(RecurrentActorCriticPolicy):
    """sb3-contrib's MlpLstmPolicy whose LSTM runs each training sequence in one call
    (see _lstm_fast_path); the results equal sb3-contrib's to round-off."""

    @staticmethod
    def _process_sequence(features, lstm_states, episode_starts, lstm):
        fast = _lstm_fast_path(features, lstm_states, episode_starts, lstm)
        if fast is not None:
            return fast
        return RecurrentActorCriticPolicy._process_sequence(
            features, lstm_states, episode_starts, lstm
        )
