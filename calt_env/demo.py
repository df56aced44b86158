"""`make demo`: a paper-5.1 rollout under force feedback, printing velocity and forces.

Run with `python -m calt_env.demo [--scenario NAME] [--seed S]`.
"""

from __future__ import annotations

import argparse

import numpy as np

import calt_env
from calt_env.policy import ProportionalPolicy, act_on_dict


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scenario", default="paper-5.1", choices=calt_env.scenarios.names())
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    env = calt_env.parallel_env(args.scenario)
    cfg = env.config
    share = cfg.payload_mass_range[0] * cfg.gravity / cfg.n_agents
    policy = ProportionalPolicy(z_force=share, gain=0.1)
    policy.reset(env.task_spec, n_envs=1, seed=args.seed)
    obs, infos = env.reset(seed=args.seed)
    print(
        f"{args.scenario}: {cfg.n_agents} agents, payload {cfg.payload_mass} kg, dt {cfg.dt} s, "
        f"{env.sim.n_substeps} sub-step(s); policy: x' = v_d + K (f^d - f), f^d_z = M g / N"
    )
    print(
        f"{'t (s)':>6} {'payload velocity (m/s)':>26} "
        + " ".join(f"{'f_' + a + ' (N)':>24}" for a in env.possible_agents)
        + f" {'sum f_z':>8}"
    )
    every = max(1, int(round(0.2 / cfg.dt)))
    step, reason, total = 0, None, 0.0
    while env.agents:
        if step % every == 0:
            _print_row(env, infos)
        obs, rewards, term, trunc, infos = env.step(act_on_dict(policy, obs))
        total += float(np.mean(list(rewards.values())))
        step += 1
        reason = next(iter(infos.values()))["termination_reason"]
    _print_row(env, infos)
    print(f"episode ended after {step} steps ({reason}); mean return per agent {total:.3f}")
    print(f"weight M_c g = {cfg.payload_mass_range[0] * cfg.gravity:.3f} N")


def _print_row(env, infos: dict) -> None:
    t = env.sim.time[0]
    v = next(iter(infos.values()))["payload_velocity"]
    forces = [infos[a]["contact_force"] for a in env.possible_agents]
    cells = " ".join(f"({f[0]:6.3f},{f[1]:6.3f},{f[2]:6.3f})" for f in forces)
    fz = sum(f[2] for f in forces)
    print(f"{t:6.2f} ({v[0]:7.4f},{v[1]:7.4f},{v[2]:7.4f})     {cells} {fz:8.3f}")


if __name__ == "__main__":
    main()
