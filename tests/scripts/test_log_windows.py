"""runs.py log-windows (dbee.runs.log_windows): per-window means of a training log against a hand computation."""

from __future__ import annotations

import json
import math

from dbee.runs.log_windows import Args, main, windows


def test_window_means_and_last_values(tmp_path, capsys):
    rows = [{"iteration": i, "s": float(i), "g": 10.0 + i} for i in range(5)]
    rows[1]["s"] = math.nan  # no episode ended: left out of the mean
    table = windows(rows, every=2, mean=("s",), last=("g",))
    assert [(r["first"], r["last"]) for r in table] == [(0, 1), (2, 3), (4, 4)]
    assert [r["s"] for r in table] == [0.0, 2.5, 4.0] and [r["g"] for r in table] == [11.0, 13.0, 14.0]
    (tmp_path / "log.jsonl").write_text("\n".join(json.dumps(r) for r in rows))
    assert main(Args(run=tmp_path, every=2, mean=("s",), last=("g",))) == 0
    assert "2-3 | 2.5 | 13" in capsys.readouterr().out
    assert main(Args(run=tmp_path / "missing")) == 2
