"""The RL-versus-baseline benchmark: one command trains, evaluates and writes the table.

    python -m train.benchmark [--timesteps 300000] [--episodes 100] [--runs runs/benchmark]
        [--models benchmarks/models] [--doc docs/benchmarks.md] [--only a,b]

For each setting it trains PPO without memory and with memory (the velocity-error integral
observation), evaluates them with the AdaptiveController, the KnownMassController oracle and
the zero policy on the same seeded episodes, and writes the table (between this command's
markers in --doc), the learning curves (PNG beside the doc), and the trained models with
their run.json (small: kept in --models so the table can be re-evaluated without training).
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
from pathlib import Path

from benchmarks.report import write_section
from train.evaluate import COLUMNS, baseline_policies, evaluate_policies
from train.policies import ModelPolicy
from train.ppo import EVAL_SEED, env_overrides, load, train

# (key, title, scenario, overrides). (b) uses the quadrotor-altitude inverse: with the
# paper's (x, y, roll) the arm cannot reach far enough down for heavy payloads, for any
# controller (docs/paper.md, "A limit of the kinematic level").
SETTINGS = (
    ("a", "paper-5.1, fixed mass 0.5 kg", "paper-5.1", {}),
    (
        "b",
        "unknown mass 0.2-2 kg (paper-5.1, altitude inverse)",
        "paper-5.1",
        {"payload_mass": (0.2, 2.0), "inverse_coordinates": (0, 1, 2)},
    ),
    ("c", "the 5.2 turn", "paper-5.2", {}),
    ("d", "N = 4 ring", "ring", {"n_agents": 4}),
)
VARIANTS = (("none", "PPO, memoryless"), ("integral", "PPO, with memory (error integral)"))
START, END = "<!-- rl-benchmark:start -->", "<!-- rl-benchmark:end -->"


def run_setting(key: str, scenario: str, overrides: dict, args) -> tuple[dict, dict]:
    """Train both variants of one setting; return (results by row, run.json by variant)."""
    results, runs = {}, {}
    for memory, label in VARIANTS:
        run_dir = args.runs / f"{key}_{memory}"
        if args.reuse and (run_dir / "model.zip").exists():
            run = json.loads((run_dir / "run.json").read_text())
        else:
            run = train(
                scenario,
                args.timesteps,
                args.n_envs,
                args.seed,
                run_dir,
                memory,
                overrides,
                n_steps=args.n_steps,
                eval_freq=args.eval_freq,
                eval_episodes=args.eval_episodes,
                progress_bar=False,
            )
        model, normalizer, run = load(run_dir)
        row = evaluate_policies(
            {label: ModelPolicy(model, normalizer)},
            scenario,
            env_overrides(overrides, memory),
            EVAL_SEED,
            args.episodes,
        )
        row[label].update(wall_clock_s=run["wall_clock_s"], timesteps=run["timesteps"])
        results.update(row)
        runs[memory] = run
        keep = args.models / f"{key}_{memory}"
        keep.mkdir(parents=True, exist_ok=True)
        for name in ("model.zip", "vecnormalize.pkl", "run.json", "eval.csv"):
            shutil.copy(run_dir / name, keep / name)
    base_kw = env_overrides(overrides, "none")
    results.update(
        evaluate_policies(
            baseline_policies(scenario, base_kw, EVAL_SEED, args.episodes),
            scenario,
            base_kw,
            EVAL_SEED,
            args.episodes,
        )
    )
    return results, runs


def table(results: dict[str, dict]) -> str:
    cols = COLUMNS + (
        ("wall_clock_s", "training (s)", "{:.0f}"),
        ("timesteps", "timesteps", "{:,.0f}"),
    )
    lines = [
        "| policy | " + " | ".join(t for _, t, _ in cols) + " |",
        "|" + " --- |" * (len(cols) + 1),
    ]
    for name, summary in results.items():
        cells = [fmt.format(summary[k]) if k in summary else "-" for k, _, fmt in cols]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_curves(key: str, title: str, results: dict, args, path: Path) -> None:
    """Evaluation return against timesteps for both variants, with the baselines as lines."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.0), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for memory, label in VARIANTS:
        with (args.runs / f"{key}_{memory}" / "eval.csv").open() as f:
            rows = list(csv.DictReader(f))
        ax.plot(
            [float(r["timesteps"]) for r in rows],
            [float(r["return"]) for r in rows],
            marker="o",
            label=label,
        )
    for name in ("AdaptiveController", "KnownMassController", "zero"):
        ax.axhline(
            results[name]["return"],
            ls="--",
            lw=1,
            label=name,
            color={
                "AdaptiveController": "tab:green",
                "KnownMassController": "k",
                "zero": "tab:gray",
            }[name],
        )
    ax.set_xlabel("timesteps (agent-steps)")
    ax.set_ylabel("evaluation return per agent")
    ax.set_yscale("symlog")
    ax.set_title(f"({key}) {title}")
    ax.legend(fontsize=7)
    fig.savefig(path)


def write_doc(sections: list[str], args) -> None:
    body = "\n".join(
        [
            START,
            "## RL against the paper's adaptive controller",
            "",
            "Generated by `python -m train.benchmark` (options recorded below); every number",
            "comes from that run on this machine. Each row is evaluated on the same "
            f"{args.episodes} seeded episodes (seed {EVAL_SEED}); PPO shares one policy across the",
            "agents (decentralized execution, local observations) and was trained with",
            f"`python -m train.ppo --timesteps {args.timesteps} --n-envs {args.n_envs} --seed "
            f"{args.seed} --n-steps {args.n_steps}` (plus `--memory integral` for the memory rows",
            "and the setting's `--set` overrides; run.json beside each model lists them).",
            f"Models: `{args.models}/<setting>_<memory>/`. Velocity RMSE is the payload's;",
            "settling is to 2 % of |v_d| and averages the episodes that settled; return is per",
            "agent. Training wall-clock is as measured, with whatever else the machine ran then.",
            "",
            *sections,
            END,
        ]
    )
    write_section(args.doc, START, END, body)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m train.benchmark",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--timesteps", type=int, default=300_000)
    parser.add_argument("--n-envs", type=int, default=16)
    parser.add_argument("--n-steps", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--eval-freq", type=int, default=50_000)
    parser.add_argument("--eval-episodes", type=int, default=32)
    parser.add_argument("--runs", type=Path, default=Path("runs/benchmark"))
    parser.add_argument("--models", type=Path, default=Path("benchmarks/models"))
    parser.add_argument("--doc", type=Path, default=Path("docs/benchmarks.md"))
    parser.add_argument("--only", default="", help="comma-separated setting keys (a,b,c,d)")
    parser.add_argument("--reuse", action="store_true", help="reuse trained runs in --runs")
    args = parser.parse_args(argv)
    only = set(filter(None, args.only.split(",")))
    sections = []
    for key, title, scenario, overrides in SETTINGS:
        if only and key not in only:
            continue
        results, _ = run_setting(key, scenario, overrides, args)
        curve = args.doc.parent / f"learning_curve_{key}.png"
        plot_curves(key, title, results, args, curve)
        text = f"### ({key}) {title}\n\n{table(results)}\n\n![learning curve]({curve.name})\n"
        print(text, flush=True)
        sections.append(text)
    write_doc(sections, args)


if __name__ == "__main__":
    main()
