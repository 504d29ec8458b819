"""scripts/judge_hardware.py end to end: the table, the report and the override layer it writes."""

from __future__ import annotations

import json
from pathlib import Path

from script_module import load_script

from dbee.asset import load_robot_params, open_stage

REPO = Path(__file__).resolve().parents[2]

judge_hardware = load_script("scripts/judge_hardware.py")


def test_judge_hardware_writes_report_and_override(tmp_path, capsys):
    assert judge_hardware.main(judge_hardware.Args(out=tmp_path)) == 0
    table = capsys.readouterr().out
    assert "| per_rotor |" in table and "| both_rotors |" in table
    report = json.loads((tmp_path / "hardware.json").read_text())
    assert {e["candidate"] for e in report["explanations"]} == {"per_rotor", "both_rotors", "power_scale", "esc_offset"}
    assert load_robot_params(open_stage(tmp_path / "doublebee_both_rotors.usda")).total_mass > 3.0


def test_a_missing_hil_folder_is_one_line(tmp_path, capsys):
    assert judge_hardware.main(judge_hardware.Args(out=tmp_path, hil=tmp_path / "nothing")) == 2
    assert "no summary.json" in capsys.readouterr().err
