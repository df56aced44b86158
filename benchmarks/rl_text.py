"""The RL benchmark report's prose that depends on the runs: which model each run was scored
with, what each learner's hyperparameters are, how fast each trained (the fixed prose is in
benchmarks/rl_template.md)."""

from __future__ import annotations

import numpy as np

from train.protocol import ALL_LEARNERS, MARL_LEARNERS, hyperparameter_source

# The template's bullet on BenchMARL's learners, when the table has them.
MARL_TEXT = (
    "- **BenchMARL learners** (train/marl.py, run in .venv-benchmarl: benchmarl 1.5, torchrl "
    "0.11): MAPPO (each agent's actor on its local observation, one critic on the env state), "
    "IPPO (local critics) and, on the settings whose sections have it (the command's "
    "--masac-only), MASAC (off-policy: BenchMARL's ratio of 1,000 SAC updates per 6,000 "
    "frames and its minibatch of 128 frames, PPO's learning rate and discount; its updates "
    "make it the table's slowest learner by far (each section's training speed), so it runs "
    "where the table's time allows); one actor shared by the "
    "agents, as for SB3. They train on the calt task of the setting (calt_env.benchmarl) "
    "through BenchMARL's own Experiment, on the same agent-step budget and the same rollout "
    "shape (environments x steps) as PPO, with PPO's learning rate, discount, GAE lambda, "
    "clip, epochs, minibatch, gradient clip and network width, and behind SB3's preprocessing: "
    "VecNormalize's observation standardization and reward scaling by a running return's "
    "standard deviation, with statistics pooled over environments and agents as SB3's are "
    "(calt_env.normalization; per-agent statistics would erase each agent's squeeze "
    "setpoint), MAPPO's state standardized alike; MAPPO and IPPO also with SB3's PPO "
    "learning-rate decay to 0 and per-minibatch advantage normalization (train.marl_settings."
    "ON_POLICY_AS_SB3, chosen on validation pilots of (d): docs/training.md), which BenchMARL "
    "lacks (MASAC keeps BenchMARL's constant learning rate). Their curves, model choice and "
    "scores come from this project's harness (the same validation and test episodes); each "
    "scored actor is rebuilt from its saved weights and observation statistics in the "
    "scoring process.\n"
)
# The template's "Model scored" bullet, for each --select rule (train/curve.py).
KEPT_TEXT = {
    "best": (
        "Each learner run is evaluated on the validation episodes {points} times along its "
        "budget (and before its first update); the model scored is the one with the best mean "
        "validation return, saved with the observation statistics it was evaluated with "
        "(`--select best`, train/curve.py: SB3's `EvalCallback(best_model_save_path=...)` "
        "rule). The choice sees validation episodes only and treats every learner alike. It "
        "was adopted after the previous table, which scored each run's last model, had shown "
        "runs whose validation return peaked mid-budget and fell by the end (a seed of (d) "
        "from 100 % to 59 % validation success over its last 190k agent-steps; the residual's "
        "seed 1 on (b) from -9.55 to -10.54, below the law); each section says where the "
        "scored models were taken. A residual's first evaluation is, to within its initial "
        "output, the adaptive law itself."
    ),
    "last": "Each run's last model is scored (`--select last`).",
}


def hyperparameter_text(key: str, learner: str) -> str:
    """Where a learner's hyperparameters come from, in words."""
    if learner in MARL_LEARNERS:
        from train.marl_settings import SAC_MINIBATCH, MarlSettings

        preprocessing = _preprocessing(MarlSettings())
        if learner == "masac":
            own = (
                f", but BenchMARL's off-policy minibatch ({SAC_MINIBATCH} frames) and update "
                f"ratio, {preprocessing}, a constant learning rate"
            )
        else:
            own = (
                f", {preprocessing}, and SB3's learning-rate decay to 0 and per-minibatch "
                "advantage normalization"
            )
        return (
            f"PPO's values ({hyperparameter_source(key, learner)}) where BenchMARL has the "
            f"knob (train.marl.table_settings){own}"
        )
    return hyperparameter_source(key, learner)


def _preprocessing(hp) -> str:
    """What a MARL learner's observations and rewards pass through, in a few words."""
    if hp.normalize:
        return "SB3's VecNormalize preprocessing pooled over agents"
    return f"rewards scaled by {hp.reward_scale:g}, no observation normalization"


def speed_text(results: dict[str, list[dict]]) -> str:
    """Each learner's training speed, agent-steps/s, median over its runs: of the whole run
    (its evaluations included) and, where every run recorded its timers (train/phase_timer.py
    for SB3, train.marl's curve for BenchMARL), of collection and of updates alone."""
    parts = []
    for learner, runs in results.items():
        whole = np.median([r["run"]["fps"] for r in runs])
        text = f"{ALL_LEARNERS[learner]} {whole:,.0f}"
        timers = [r["run"].get("timers") for r in runs]
        if all(timers):
            steps = np.array([r["run"]["timesteps"] for r in runs], dtype=float)
            split = {k: np.median(steps / [max(t[k], 1e-9) for t in timers])
                     for k in ("collection_s", "training_s")}  # fmt: skip
            text += (
                f" (collection {split['collection_s']:,.0f}, updates {split['training_s']:,.0f})"
            )
        parts.append(text)
    return (
        " Training speed, agent-steps per second of each run's wall time, evaluations "
        "included (median over seeds; the machine was shared, see above): " + "; ".join(parts) + "."
    )


def kept_text(results: dict[str, list[dict]]) -> str:
    """Where each run's scored model was taken, as a share of its budget (the seeds in order):
    the best one on its validation curve (train/curve.py) or the last."""
    parts = []
    for learner, runs in results.items():
        kept = [r["run"].get("selected", {"rule": "last"}) for r in runs]
        if all(k["rule"] == "last" for k in kept):
            continue
        shares = ", ".join(
            f"{k.get('timesteps', r['run']['timesteps']) / r['run']['timesteps']:.0%}"
            for k, r in zip(kept, runs)
        )
        parts.append(f"{ALL_LEARNERS[learner]} {shares}")
    if not parts:
        return ""
    return " Model scored, taken at this share of each seed's budget: " + "; ".join(parts) + "."
