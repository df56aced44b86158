"""benchmarks.marl_pilots: docs/training.md's pilot table is what the stored pilots give,
and each pilot's command line sets what the pilot ran with."""

from __future__ import annotations

from pathlib import Path

from benchmarks.marl_pilots import (
    END,
    START,
    changed_fields,
    command,
    read_pilot,
    read_pilots,
    section,
)

ROOT = Path(__file__).resolve().parents[1]
PILOTS = ROOT / "benchmarks" / "pilots"


def test_the_docs_table_is_the_stored_pilots():
    pilots = read_pilots(PILOTS)
    assert len(pilots) >= 6
    doc = (ROOT / "docs" / "training.md").read_text()
    stored = START + doc.split(START, 1)[1].split(END, 1)[0] + END
    assert stored == section(pilots, Path("benchmarks/pilots"))


def test_a_pilots_command_undoes_what_the_table_adds():
    pilot = read_pilot(PILOTS / "d_ippo_s0_default")
    assert changed_fields(pilot) == {}  # BenchMARL's defaults on PPO's values
    assert changed_fields(pilot, table=True) == {
        "lr_schedule": "constant", "normalize_advantage": False
    }  # fmt: skip
    assert "--seed 0" in command(pilot) and '"lr_schedule": "constant"' in command(pilot)
    both = read_pilot(PILOTS / "d_ippo_s0_both")
    assert "--hp" not in command(both)  # the table's settings
