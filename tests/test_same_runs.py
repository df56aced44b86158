"""tools.same_runs: two folders of benchmark runs compared by curve and test scores, the
wall-clock column left out."""

from __future__ import annotations

import json
from pathlib import Path

from tools.same_runs import differences, main


def _run(folder: Path, wall: float, score: float) -> None:
    folder.mkdir(parents=True)
    (folder / "eval.csv").write_text(f"timesteps,wall_clock_s,return\n0,{wall},-5.0\n")
    result = {"episodes": [{"return": score}], "long_episodes": [{"return": 2 * score}]}
    (folder / "result.json").write_text(json.dumps(result))


def test_equal_runs_pass_whatever_their_wall_time_and_a_changed_score_fails(tmp_path, capsys):
    _run(tmp_path / "a" / "b_none_s0", 1.0, -3.0)
    _run(tmp_path / "b" / "b_none_s0", 9.0, -3.0)  # slower, same numbers
    _run(tmp_path / "a" / "b_none_s1", 1.0, -3.0)  # in one folder only: not compared
    assert differences(tmp_path / "a", tmp_path / "b") == (["b_none_s0"], [])
    assert main([str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    _run(tmp_path / "c" / "b_none_s0", 1.0, -3.0000001)
    names, lines = differences(tmp_path / "a", tmp_path / "c")
    assert lines == ["b_none_s0: test scores differ"]
    assert main([str(tmp_path / "a"), str(tmp_path / "c")]) == 1
    assert "1 differ" in capsys.readouterr().out
