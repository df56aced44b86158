"""The developer tools of tools/: A/B timing against a revision (tools.paired), numba's
compile time (tools.compile_time), where a batched step's time goes (tools.step_overheads).
They print to the terminal and write no file."""

import json

import pytest


def test_step_overheads_split_the_step_into_kernel_python_and_adapter():
    from tools.step_overheads import batch_shares, vec_env_shares

    b = batch_shares(8, 3)  # unthreaded: the batch calls its compiled kernel directly
    assert 0.0 < b["kernel"] <= b["step"] and b["autoreset"] >= 0.0
    from calt_env.physics.kernel import PARALLEL_MIN_AGENTS

    b = batch_shares(PARALLEL_MIN_AGENTS, 2)  # x 4 agents: threaded, through step
    assert 0.0 < b["kernel"] <= b["step"]
    v = vec_env_shares(8, 3)
    assert 0.0 <= v["adapter"] < v["step_wait"]  # the batch's own calls were timed


def test_paired_rewrites_the_package_to_its_own_name():
    from tools.paired import rewrite_package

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

    import calt_env
    from tools import paired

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


def test_compile_time_measures_every_stage_and_refuses_bad_input(capsys):
    """tools.compile_time: each stage runs and is timed (here in this process, on
    kernels the suite has compiled or compiles now), the table compares per stage and in
    sum, and bad input is refused before any child starts."""
    from tools import compile_time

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


@pytest.mark.parametrize("tool", ["paired", "compile_time", "step_overheads"])
def test_the_tools_write_no_doc_section(tool, capsys):
    """A tool prints; --write (the benchmarks' option to rewrite a doc section) is refused."""
    import importlib

    module = importlib.import_module(f"tools.{tool}")
    argv = (
        ["--write", "docs/benchmarks.md"]
        if tool == "step_overheads"
        else ["HEAD", "--write", "x.md"]
    )
    with pytest.raises(SystemExit) as exit_info:
        module.main(argv)
    assert exit_info.value.code == 2
    assert "unrecognized arguments: --write" in capsys.readouterr().err
    assert "<!--" not in importlib.util.find_spec(f"tools.{tool}").loader.get_source(
        f"tools.{tool}"
    )
