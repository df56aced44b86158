"""The benchmarks' own logic: the throughput timing helper and its verdicts on the targets, and
the other benchmark commands' tables and refusals."""

import json
import time

import pytest

from benchmarks.throughput import (
    WINDOWS,
    _grid_targets,
    _targets,
    batch_rate,
    path_times,
    rate,
    rates,
)


def test_rate_reports_work_per_second_of_the_fastest_window():
    calls = []
    per_call = rate(lambda: calls.append(1), 1.0, 0.03)
    assert per_call > 1e4  # appending to a list is far faster than 100 us
    assert len(calls) > 3  # one warm-up, then calls in every window


def _verdicts(rows: list[str]) -> dict[str, str]:
    """{target: verdict} of a targets table's rows."""
    table = [r for r in rows if r.startswith("| ") and "target |" not in r and "---" not in r]
    return {r.split("|")[1].strip(): r.rsplit("|", 2)[-2].strip() for r in table}


def test_target_verdicts():
    verdicts = _verdicts(_targets(parallel=13.0, vec=0.5, floor=5.2, share=0.022))
    parallel, share, withdrawn = verdicts.values()
    assert parallel == "met" and share == "not met"  # 2.2 % against the 2 % bar
    assert "below 10x: no SB3 VecEnv of 16,384 entries meets the target here" in withdrawn
    assert list(_verdicts(_targets(13.0, 0.8, 12.5, 0.019)).values())[:2] == ["met", "met"]
    near = _targets(parallel=13.0, vec=0.8, floor=12.5, share=0.02)
    assert "the dicts alone take 80% of the time a 10x step may take" in "".join(near)
    missing = _targets(parallel=None, vec=None, floor=None, share=None)
    assert sum("not measured" in r for r in missing) == 2


def test_grid_target_verdicts():
    rows = "".join(_grid_targets(batch=2.5, gym_vec=1.9, vec=1.1))
    assert "| 2.50x | met |" in rows and "| 1.90x | not met |" in rows
    assert "| 1.10x | not met |" in rows
    assert "".join(_grid_targets(None, None, None)).count("not measured") == 3


def test_step_overheads_split_the_step_into_kernel_python_and_adapter():
    from benchmarks.step_overheads import batch_shares, vec_env_shares

    b = batch_shares(8, 3)  # unthreaded: the batch calls its compiled kernel directly
    assert 0.0 < b["kernel"] <= b["step"] and b["autoreset"] >= 0.0
    from calt_env.physics.kernel import PARALLEL_MIN_AGENTS

    b = batch_shares(PARALLEL_MIN_AGENTS, 2)  # x 4 agents: threaded, through step
    assert 0.0 < b["kernel"] <= b["step"]
    v = vec_env_shares(8, 3)
    assert 0.0 <= v["adapter"] < v["step_wait"]  # the batch's own calls were timed


def test_batch_rate_reports_the_paths_its_steps_took():
    per_second, paths = batch_rate(8, 2, 0.03)
    assert per_second > 0.0
    assert abs(paths["exact"] + paths["mixed"] + paths["rk4"] - 1.0) < 1e-12
    assert paths["rk4_agents"] < 1.0 - paths["exact"] + 1e-12  # mixed steps: some agents
    rk4 = batch_rate(8, 2, 0.03, "rk4")[1]
    assert rk4["rk4"] == 1.0 and rk4["rk4_agents"] == 1.0
    # small actions, in a pool that does not drift: closed form at every step, however many
    # steps the budget allows (a drifting pool of them reached the singularity in 0.1 s)
    assert batch_rate(8, 2, 0.3, scale=0.05, antithetic=True)[1]["exact"] == 1.0
    t = path_times(2, 0.03, B=8)
    assert min(t["exact"], t["rk4_small"], t["as_run"], t["rk4"]) > 0.0
    assert t["small_exact_share"] == 1.0 and 0.0 <= t["rk4_agents"] <= 1.0


def test_rllib_speed_compares_the_batched_runner_with_the_copies_of_the_same_width():
    from benchmarks.rllib_speed import _batched_verdict

    def m(rate, sample):
        return {"rate": rate, "sample_rate": sample}

    rows = [("ippo", 1, 4, False, m(300.0, 900.0)), ("ippo", 1, 4, True, m(330.0, 1350.0)),
            ("ippo", 1, 16, False, m(400.0, 1000.0))]  # fmt: skip
    text = _batched_verdict(rows)
    assert "1 x 4: 1.10x the training rate and 1.50x the sampling rate" in text
    assert "1 x 16" not in text  # no batched row of that width
    assert "No row" in _batched_verdict(rows[:1])


def test_thread_wakeup_reports_each_layer_and_the_ones_that_did_not_run(monkeypatch, capsys):
    from benchmarks import thread_wakeup

    def child(serial: float, threaded: float, one: float, two: float) -> dict:
        return {
            "synthetic": {str(g): (serial, threaded) for g in thread_wakeup.GAPS_MS},
            "batch": {str(B): (one, two) for B in thread_wakeup.BATCHES},
        }

    figures = {
        "workqueue": child(1.6e-3, 1.6e-3, 2e6, 2.2e6),
        "tbb": child(1.6e-3, 0.8e-3, 2e6, 3.3e6),
    }
    monkeypatch.setattr(thread_wakeup, "_measure", lambda layer: dict(figures[layer], layer=layer))
    assert thread_wakeup.main(["--rounds", "2"]) == 0
    out = capsys.readouterr().out
    assert "workqueue 2 of 2, tbb 2 of 2" in out
    assert "| workqueue | 1.00x (1.60 ms) | 1.00x (1.60 ms) | 1.00x (1.60 ms) |" in out
    assert "| tbb | 2.00x (0.80 ms) |" in out and "2.00M, 3.30M, 1.65x" in out
    assert "tbb / workqueue on 2 threads at B = 4096: 1.50x." in out
    monkeypatch.setattr(
        thread_wakeup,
        "_measure",
        lambda layer: None if layer == "tbb" else dict(figures[layer], layer=layer),
    )
    thread_wakeup.main(["--rounds", "1"])
    out = capsys.readouterr().out
    assert "tbb 0 of 1" in out and "Not measured (no child ran it; see stderr): tbb." in out
    assert "| tbb |" not in out


def test_paired_rewrites_the_package_to_its_own_name():
    from benchmarks.paired import rewrite_package

    source = (
        "import calt_env\nfrom calt_env import task_kernel\nfrom calt_env.physics import kernel\n"
        'x = calt_env.scenarios\nID = "calt_env/CooperativeTransport-v0"\nmy_calt_env = 1\n'
    )
    assert rewrite_package(source) == (
        "import calt_env_rev\nfrom calt_env_rev import task_kernel\n"
        "from calt_env_rev.physics import kernel\nx = calt_env_rev.scenarios\n"
        'ID = "calt_env_rev/CooperativeTransport-v0"\nmy_calt_env = 1\n'
    )


def test_paired_finds_a_package_identical_to_itself_and_refuses_bad_input(tmp_path, capsys):
    import pytest

    import calt_env
    from benchmarks import paired

    result = paired.compare(calt_env, calt_env, paired.Case("ring", (("n_agents", 2),), 8), 8)
    assert result["identical"] and result["q"] == 0.0 and result["x_c"] == 0.0
    assert result["n_agents"] == 2 and result["new"] > 0.0 and result["old"] > 0.0
    bare = paired.Case("ring", (("n_agents", 3),), 8, 0.5, bare=True)  # TransportSim.step
    result = paired.compare(calt_env, calt_env, bare, 8)
    assert result["identical"] and result["q"] == 0.0 and result["n_agents"] == 3
    with pytest.raises(ValueError, match="REV: git archive 'no-such-revision' failed"):
        paired.checkout("no-such-revision", tmp_path)
    assert paired.main(["HEAD", "--cases", "ring4-random,nonsense"]) == 2  # before any work
    assert "--cases: unknown ['nonsense']" in capsys.readouterr().err


def test_compile_time_measures_every_stage_and_refuses_bad_input(tmp_path, capsys):
    """benchmarks.compile_time: each stage runs and is timed (here in this process, on
    kernels the suite has compiled or compiles now), the table compares per stage and in
    sum, and bad input is refused before any child starts."""
    from benchmarks import compile_time

    assert compile_time.main(["--child", "calt_env"]) == 0  # what a child prints
    seconds = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert list(seconds) == list(compile_time.STAGES)
    assert all(isinstance(s, float) and s >= 0.0 for s in seconds.values())
    assert seconds["ring-4 first step"] > 0.0  # a step, compiled or not, takes CPU time
    old = dict(zip(compile_time.STAGES, (10.0, 100.0, 50.0, 40.0)))
    new = dict(zip(compile_time.STAGES, (10.0, 25.0, 2.0, 40.0)))
    rows = compile_time.table("abc123", old, new)
    assert rows[0] == "| stage | abc123, s | working tree, s | abc123 / working tree |"
    assert "| ring-4 first step | 100.0 | 25.0 | 4.00x |" in rows
    assert rows[-1] == "| all stages | 200.0 | 77.0 | 2.60x |"
    new["ring-4 sim step"] = 0.0
    assert "| ring-4 sim step | 50.0 | 0.0 | - |" in compile_time.table("abc123", old, new)
    assert compile_time.main([]) == 2
    assert "REV: give the git revision" in capsys.readouterr().err
    assert compile_time.main(["HEAD", "--write", str(tmp_path)]) == 2
    assert "--write" in capsys.readouterr().err


def test_rates_interleave_the_windows_of_every_stepper():
    """rates() gives each stepper one window per round, in turn (so that compared envs share
    the machine's phases), and reports each one's own work per second."""
    order: list[str] = []

    def stepper(name: str, seconds: float):
        def fn():
            order.append(name)
            time.sleep(seconds)

        return fn

    got = rates(
        {"fast": (stepper("fast", 0.0005), 2.0), "slow": (stepper("slow", 0.002), 1.0)}, 0.06
    )
    assert got["fast"] > 3 * got["slow"]  # 2 units per 0.5 ms against 1 per 2 ms: ~8x
    assert 100 < got["slow"] < 600
    runs = [name for i, name in enumerate(order) if i == 0 or order[i - 1] != name]
    assert runs == ["fast", "slow"] * (1 + WINDOWS)  # warm-ups, then a window of each per round


def test_schedule_steps_both_schedules_quiet_and_beside_a_busy_core(capsys, tmp_path):
    """A real, tiny run: each B timed quiet and beside the spinning child, the schedule
    calt_env picks named, kernel.SHARED_FROM put back, the section written."""
    from benchmarks import schedule
    from calt_env.physics import kernel

    shared_from = kernel.SHARED_FROM
    doc = tmp_path / "bench.md"
    args = ["--batches", f"{2 * kernel.CHUNK}", "--rounds", "1", "--steps", "2"]
    assert schedule.main([*args, "--write", str(doc)]) == 0
    section = capsys.readouterr().out.split("<!-- schedule:start -->")[1]
    rows = [line for line in section.splitlines() if line.startswith(f"| {2 * kernel.CHUNK} x 4 |")]
    assert [row.split(" | ")[1] for row in rows] == ["quiet", "busy core"]
    used = "a share per thread" if kernel.use_threads(2 * kernel.CHUNK, 4) else "serial"
    assert all(f"| {used}" in row for row in rows)
    assert shared_from == kernel.SHARED_FROM
    assert "<!-- schedule:start -->" in doc.read_text()


@pytest.mark.parametrize("batches", ["", "0", "64,x"])
def test_schedule_refuses_bad_batches(batches, capsys):
    from benchmarks import schedule

    assert schedule.main(["--batches", batches]) != 0
    assert "--batches" in capsys.readouterr().err


def test_steal_text_is_the_stolen_share_between_two_readings():
    from benchmarks.report import cpu_times, steal_text

    assert steal_text((10, 1000), (15, 2000)) == "0.5% of CPU time"
    assert steal_text(None, (15, 2000)).startswith("not known")
    assert steal_text((10, 1000), (10, 1000)).startswith("not known")  # no time passed
    reading = cpu_times()
    if reading is not None:  # Linux
        stolen, total = reading
        assert 0 <= stolen <= total and total > 0


def test_env_clock_sums_the_time_of_the_vec_env_step_and_passes_results_on():
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    from benchmarks.throughput import _clock_env

    class Venv:
        step = VecEnv.step  # step_async, then step_wait: what SB3's rollout calls

        def step_async(self, actions):
            time.sleep(0.01)

        def step_wait(self):
            time.sleep(0.02)
            return "result"

    venv = Venv()
    clock = _clock_env(venv)
    assert venv.step(None) == "result"
    assert 0.03 <= clock.seconds < 0.5
