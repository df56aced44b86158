"""Where the RL table's runs are kept, and when a stored run may stand for one trained now.

* `reusable`: a stored run equals what a job asks, trained on HEAD's env and code with the
  installed versions of the libraries that train it (train/provenance.py).
* `keep_models` / `adopt`: the copy in --models (benchmarks/models) that `--report-only`
  rebuilds the section from; `adopt` merges another invocation's copy (BenchMARL's learners,
  trained in .venv-benchmarl).
* The invocation records (INVOCATION): the wall time and load averages of each training
  invocation, and which runs it trained, so that a table built over several invocations
  states what its runs cost.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import Any

from train.protocol import MARL_LEARNERS, MEMORY_OF, SETTINGS, Setting

# The libraries whose version a reused run must share with this install: they train it.
TRAINED_BY = ("torch", "stable-baselines3", "sb3-contrib", "numba", "numpy")
MARL_TRAINED_BY = ("torch", "numba", "numpy", "benchmarl", "torchrl", "tensordict")
INVOCATION = "invocation.json"  # in --runs and --models: the training invocations' figures


def reusable(stored: dict, job: Any, setting: Setting) -> bool:
    """True when a stored result was trained as `job` asks (the same setting, learner, seed,
    budget, hyperparameters, residual and curve evaluations; the test episodes do not matter,
    a reused run is scored again) on an env with HEAD's fingerprint, by HEAD's training code
    and with the installed versions of the libraries that train (TRAINED_BY)
    (train/provenance.py): only then may it stand for a run trained now."""
    from train.ppo import env_overrides
    from train.provenance import (
        MARL_TRAINING_CODE,
        TRAINING_CODE,
        env_fingerprint,
        training_code_hash,
        versions,
    )

    ignore = ("reuse", "run_dir", "test_episodes")

    def as_json(value) -> str:  # tuples as lists, keys sorted: as result.json holds them
        return json.dumps(json.loads(json.dumps(value)), sort_keys=True)

    def key(values: dict) -> str:
        return as_json({k: v for k, v in values.items() if k not in ignore})

    run = stored.get("run", {})
    origin = run.get("provenance", {})
    if key(stored.get("job", {})) != key(asdict(job)) or run.get("scenario") != setting.scenario:
        return False
    if as_json(run.get("overrides")) != as_json(setting.overrides):
        return False
    marl = job.learner in MARL_LEARNERS
    installed = versions()
    stored_versions = origin.get("versions", {})
    if any(stored_versions.get(n) != installed[n] for n in MARL_TRAINED_BY if marl) or any(
        stored_versions.get(n) != installed[n] for n in TRAINED_BY if not marl
    ):
        return False
    env_kw = env_overrides(setting.overrides, MEMORY_OF[job.learner])
    code = MARL_TRAINING_CODE if marl else TRAINING_CODE
    return origin.get("env_fingerprint") == env_fingerprint(
        setting.scenario, env_kw
    ) and origin.get("training_code") == training_code_hash(code)


def stored_results(jobs: list[Any]) -> list[dict]:
    """The stored result of every job, for --report-only: ValueError naming the first run
    that is missing, stale (`reusable` refuses it) or scored on other test episodes."""
    results = []
    for job in jobs:
        path = Path(job.run_dir) / "result.json"
        if not path.exists():
            raise ValueError(f"--report-only: {path} is missing; train it (--reuse) first")
        stored = json.loads(path.read_text())
        if not reusable(stored, job, SETTINGS[job.setting]):
            raise ValueError(f"--report-only: {path} is not HEAD's run; retrain it (--reuse)")
        if stored["job"]["test_episodes"] != job.test_episodes:
            raise ValueError(
                f"--report-only: {path} was scored on {stored['job']['test_episodes']} test "
                f"episodes, not {job.test_episodes}; score it again (--reuse)"
            )
        # where the run is now (a copy in --models reads its curve from there)
        results.append({**stored, "job": {**stored["job"], "run_dir": job.run_dir}})
    return results


def keep_models(results: list[dict], models: Path, record: dict | None = None) -> None:
    """Copy each run's model and statistics (a BenchMARL run's policy.pt), run.json, eval.csv
    and result.json to `models`, and add the invocation's record (its wall time and loads,
    INVOCATION) to those kept there, so that `--report-only --runs MODELS` rebuilds the
    section from the copy."""
    models.mkdir(parents=True, exist_ok=True)
    for result in results:
        src = Path(result["job"]["run_dir"])
        dst = models / src.name
        dst.mkdir(parents=True, exist_ok=True)
        marl = (src / "policy.pt").exists()
        policy = ("policy.pt",) if marl else ("model.zip", "vecnormalize.pkl")
        for name in (*policy, "run.json", "eval.csv", "result.json"):
            shutil.copy(src / name, dst / name)
    if record is not None:
        record_invocation(models / INVOCATION, record, run_names(models))


def adopt(source: Path, models: Path) -> list[str]:
    """Copy the runs kept in `source` (another invocation's --models, e.g. the BenchMARL
    learners' from .venv-benchmarl) into `models`, with their invocations' records; the
    names of the runs copied. The table can so be built over several invocations."""
    names = sorted(run_names(source))
    if not names:
        raise ValueError(f"--adopt: {source} holds no run folder with a result.json")
    models.mkdir(parents=True, exist_ok=True)
    for name in names:
        shutil.copytree(source / name, models / name, dirs_exist_ok=True)
    records = _explicit(invocation_records(models / INVOCATION), run_names(models) - set(names))
    records += _explicit(invocation_records(source / INVOCATION), set(names))
    _write_records(models / INVOCATION, _owning(records, run_names(models)))
    return names


def _explicit(records: list[dict], names: set[str]) -> list[dict]:
    """The records with every run they own among `names` listed as trained: a record of the
    earlier single-record file (trained None) owns the runs of its own folder, and must not
    come to own another folder's once the two are merged."""
    return [
        {**r, "trained": sorted(n for n in names if _owner(records, n) == i)}
        if r["trained"] is None else r
        for i, r in enumerate(records)
    ]  # fmt: skip


def run_names(folder: Path) -> set[str]:
    return {p.parent.name for p in folder.glob("*/result.json")}


def invocation_records(path: Path) -> list[dict]:
    """The training invocations recorded in `path` (INVOCATION), oldest first: each with its
    wall_s, loads (the 1-minute load average at each trained run's end), trained and reused
    (run folder names). The single-invocation file of earlier versions is one record whose
    trained is None: every run it does not list as reused."""
    if not path.exists():
        return []
    data = json.loads(path.read_text())
    if "invocations" in data:
        return list(data["invocations"])
    return [{
        "wall_s": data.get("wall_s"), "loads": data.get("loads", []), "trained": None,
        "reused": sorted(Path(d).name for d in data.get("reused", [])),
        **({"note": data["note"]} if "note" in data else {}),
    }]  # fmt: skip


def _owner(records: list[dict], name: str) -> int | None:
    """The index of the record that trained run `name`: the latest listing it as trained,
    else the latest without a list that does not list it as reused; None: none did."""
    for i in reversed(range(len(records))):
        if name in (records[i]["trained"] or ()):
            return i
    for i in reversed(range(len(records))):
        if records[i]["trained"] is None and name not in records[i]["reused"]:
            return i
    return None


def _owning(records: list[dict], names: set[str]) -> list[dict]:
    """The records that trained at least one of the runs `names` (the others' runs were all
    trained again since)."""
    owners = {_owner(records, name) for name in names}
    return [r for i, r in enumerate(records) if i in owners]


def _write_records(path: Path, records: list[dict]) -> None:
    path.write_text(json.dumps({"invocations": records}, indent=1))


def record_invocation(path: Path, record: dict, names: set[str]) -> None:
    """Add an invocation's record to those in `path`, keeping those that trained one of the
    runs `names`."""
    _write_records(path, _owning(invocation_records(path) + [record], names))


def invocation_figures(path: Path, names: set[str]) -> tuple[float, list[float], set[str], int]:
    """(wall time s summed over the invocations that trained the runs `names`, their loads,
    the runs none of them trained (reused from before any record), how many invocations)."""
    records = _owning(invocation_records(path), names)
    walls = [r["wall_s"] for r in records]
    wall = float(sum(walls)) if walls and None not in walls else float("nan")
    loads = [x for r in records for x in r["loads"]]
    reused = {n for n in names if _owner(records, n) is None}
    return wall, loads, reused, len(records)
