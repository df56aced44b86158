"""Where an SB3 run's wall time goes: collecting rollouts, updating the networks, and the
callbacks (the validation curve's evaluations and the checkpoints).

`PhaseTimer(inner)` wraps the run's callbacks and forwards every hook to them unchanged, so
training is the same with or without it; it reads the clock at SB3's phase boundaries
(OnPolicyAlgorithm.learn: collect_rollouts between on_rollout_start and on_rollout_end, then
train() until the next on_rollout_start or on_training_end). The same three figures as the
BenchMARL learners' (train/marl.py), so docs/benchmarks.md prints them side by side.
"""

from __future__ import annotations

import time

from stable_baselines3.common.callbacks import BaseCallback


class PhaseTimer(BaseCallback):
    """Seconds spent in collection (env steps and policy inference, callbacks excluded), in
    updates, and in the wrapped callbacks' own work: `timers`, {"collection_s",
    "training_s", "evaluation_s"}."""

    def __init__(self, inner: BaseCallback) -> None:
        super().__init__()
        self.inner = inner
        self.timers = {"collection_s": 0.0, "training_s": 0.0, "evaluation_s": 0.0}
        self._mark = time.perf_counter()
        self._updating = False

    def _init_callback(self) -> None:
        self.inner.init_callback(self.model)

    def _on_training_start(self) -> None:
        self.inner.on_training_start(self.locals, self.globals)
        self._mark = time.perf_counter()

    def _on_rollout_start(self) -> None:
        self._lap("training_s" if self._updating else "collection_s")
        self._updating = False
        self.inner.on_rollout_start()

    def _on_step(self) -> bool:
        self._lap("collection_s")
        carry_on = self.inner.on_step()
        self._lap("evaluation_s")
        return carry_on

    def update_child_locals(self, locals_: dict) -> None:
        self.inner.update_locals(locals_)

    def _on_rollout_end(self) -> None:
        self._lap("collection_s")
        self.inner.on_rollout_end()
        self._lap("evaluation_s")
        self._updating = True

    def _on_training_end(self) -> None:
        self._lap("training_s" if self._updating else "collection_s")
        self.inner.on_training_end()
        self._lap("evaluation_s")

    def _lap(self, phase: str) -> None:
        """Add the time since the last lap to `phase`."""
        now = time.perf_counter()
        self.timers[phase] += now - self._mark
        self._mark = now
