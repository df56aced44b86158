"""The command-line tools on bad input: one line naming the problem, exit code 2, no empty
output folder; missing extras named before any work; the first-compile notice."""

from __future__ import annotations

import importlib.util
import io

import pytest

import calt_env
from benchmarks import throughput
from calt_env import batch as batch_module
from calt_env.baselines import __main__ as baselines_cli
from calt_env.cli import CliError, command_line, existing_dir, output_dir, writable_file
from calt_env.extras import MissingExtraError, require


def _one_line_error(capsys, prog: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(prog) and ": error: " in err[0]  # a subcommand adds its name
    return err[0]


def _hide(monkeypatch, module: str) -> None:
    real = importlib.util.find_spec

    def find_spec(name, *args, **kwargs):
        return None if name == module else real(name, *args, **kwargs)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)


PAPER = "python -m calt_env.baselines"


def test_paper_bad_seed_one_line_exit_2_no_out_dir(tmp_path, capsys):
    out = tmp_path / "a" / "paper"
    assert baselines_cli.main(["paper", "--seed", "-1", "--out", str(out)]) == 2
    assert "--seed" in _one_line_error(capsys, PAPER)
    assert not (tmp_path / "a").exists()


def test_paper_out_is_a_file(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("x")
    assert baselines_cli.main(["paper", "--out", str(target)]) == 2
    assert "is not a folder" in _one_line_error(capsys, PAPER)


@pytest.mark.parametrize("argv", [["paper", "--bogus"], ["nope"], [], ["paper", "--seed", "x"]])
def test_paper_bad_command_line(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        baselines_cli.main(argv)
    assert exc.value.code == 2
    _one_line_error(capsys, PAPER)


def test_paper_without_matplotlib_fails_before_any_work(tmp_path, capsys, monkeypatch):
    _hide(monkeypatch, "matplotlib")
    out = tmp_path / "paper"
    assert baselines_cli.main(["paper", "--out", str(out)]) == 2
    assert 'pip install "calt-env[plot]"' in _one_line_error(capsys, PAPER)
    assert not out.exists()


def test_make_vec_env_without_sb3_names_the_extra(monkeypatch):
    _hide(monkeypatch, "stable_baselines3")
    with pytest.raises(MissingExtraError, match=r'pip install "calt-env\[train\]"'):
        calt_env.make_vec_env("paper-5.1", n_envs=1)


def test_rendering_without_matplotlib_fails_at_construction(monkeypatch):
    _hide(monkeypatch, "matplotlib")
    with pytest.raises(MissingExtraError, match="plot"):
        calt_env.parallel_env("paper-5.1", render_mode="rgb_array")
    calt_env.parallel_env("paper-5.1")  # no render mode: no matplotlib needed


def test_require_unknown_extra():
    with pytest.raises(ValueError, match="extra"):
        require("nope", "x")


@pytest.mark.parametrize(
    "argv, option",
    [(["--budget", "0"], "--budget"), (["--write", "/no/such/folder/b.md"], "--write")],
)
def test_throughput_bad_options(argv, option, capsys):
    assert throughput.main(argv) == 2
    assert option in _one_line_error(capsys, "python -m benchmarks.throughput")


def test_output_dir_removes_what_it_created_when_the_body_fails(tmp_path):
    out = tmp_path / "x" / "y"
    with pytest.raises(RuntimeError), output_dir(out):
        raise RuntimeError("boom")
    assert not (tmp_path / "x").exists()
    keep = tmp_path / "keep"
    with pytest.raises(RuntimeError), output_dir(keep):
        (keep / "partial.txt").write_text("kept: not empty")
        raise RuntimeError("boom")
    assert (keep / "partial.txt").exists()


def test_writable_file_and_command_line(tmp_path):
    writable_file(tmp_path / "ok.md", "--write")
    with pytest.raises(CliError, match="folder"):
        writable_file(tmp_path, "--write")
    assert command_line("python -m x", ["--a", "b c"]) == "python -m x --a 'b c'"
    assert command_line("python -m x", []) == "python -m x"


def test_first_compile_notice(monkeypatch):
    stream = io.StringIO()
    monkeypatch.setattr(batch_module, "_announced", False)
    monkeypatch.setattr(batch_module, "kernel_ready", lambda layout_code: False)
    assert batch_module.announce_first_compile(48, stream)
    assert "compiling" in stream.getvalue()
    assert not batch_module.announce_first_compile(48, stream)  # once per process


def test_kernel_ready_after_a_step():
    env = calt_env.parallel_env("paper-5.1")
    env.reset(seed=0)
    env.step({a: env.action_space(a).sample() for a in env.agents})
    assert batch_module.kernel_ready(env.sim.layout_code)


def test_existing_dir(tmp_path):
    (tmp_path / "run.json").write_text("{}")
    assert existing_dir(tmp_path, "run", "run.json") == tmp_path
    with pytest.raises(CliError, match="run: no folder"):
        existing_dir(tmp_path / "missing", "run")
    with pytest.raises(CliError, match="holds no model.zip"):
        existing_dir(tmp_path, "run", "model.zip")
