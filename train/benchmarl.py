"""BenchMARL's Hydra CLI with the calt tasks registered (calt_env.benchmarl).

    python -m train.benchmarl algorithm=mappo task=calt/ring
    python -m train.benchmarl algorithm=ippo task=calt/setting_b seed=1 \
        experiment.max_n_frames=600_000 experiment.loggers=[csv]
    python -m train.benchmarl algorithm=mappo task=calt/ring task.n_agents=6

Every argument is a Hydra override of BenchMARL's config (benchmarl/conf/config.yaml:
algorithm, task, model, critic_model, experiment.*, seed; `task.*` are the fields of the
task's YAML file in calt_env/benchmarl_conf/task/calt/), passed on as they are;
`--help algorithm=mappo task=calt/ring` lists the config groups and the composed config,
`--cfg job` prints it. Needs the `benchmarl` extra (.venv-benchmarl, `make
setup-benchmarl`). Run it as a module from the checkout, as above: `python
train/benchmarl.py` would put train/ on sys.path, where this file would shadow the benchmarl
package.
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> None:
    """Register the calt tasks, then run benchmarl.run.hydra_experiment on argv (default
    sys.argv[1:]), which reads its overrides from sys.argv."""
    from calt_env.benchmarl import register

    register()
    from benchmarl.run import hydra_experiment

    if argv is not None:
        sys.argv = [sys.argv[0], *argv]
    hydra_experiment()


if __name__ == "__main__":
    main()
