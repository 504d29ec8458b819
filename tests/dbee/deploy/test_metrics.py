"""dbee.deploy.metrics: the paper's common trial window and its two savings, in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from dbee.deploy.metrics import COMMON_WINDOW_S, Series, common_window, savings


def constant_power(watts: float, seconds: float) -> Series:
    t = np.linspace(0.0, seconds, 501)
    zeros = np.zeros_like(t)
    return Series(t, zeros, t, np.zeros((len(t), 2)), t, np.full_like(t, watts), watts * t, t,
                  np.zeros((len(t), 3)), zeros)  # fmt: skip


def test_the_common_window_is_the_last_3_1_s_of_each_trial():
    series = constant_power(100.0, 6.0)
    window = common_window(series, end=5.0, length=COMMON_WINDOW_S)
    assert (window["start_s"], window["end_s"]) == pytest.approx((1.9, 5.0))
    assert window["energy_j"] == pytest.approx(310.0) and window["power_w_mean"] == pytest.approx(100.0)
    short = common_window(series, end=2.0, length=COMMON_WINDOW_S)  # a trial shorter than the window: from 0 s
    assert short["start_s"] == 0.0 and short["energy_j"] == pytest.approx(200.0)


def test_both_savings_as_the_paper_states_them():
    """The paper's 38.0 % (average power) and 37.7 % (energy over the same 3.1 s) from its own numbers: a trial
    at 119 W over its own 3.1 s against one at 192 W, each common window 3.1 s long."""
    rl = {"power_w_mean": 119.0, "common": {"start_s": 0.0, "end_s": 3.1, "energy_j": 356.0}}
    d1 = {"power_w_mean": 192.0, "common": {"start_s": 0.0, "end_s": 3.1, "energy_j": 571.0}}
    out = savings({"rl": rl, "decouple_1": d1})
    assert out["power_saving_pct"] == pytest.approx(38.0, abs=0.05)
    assert out["common_energy_saving_pct"] == pytest.approx(37.7, abs=0.05)
    assert out["common_window_s"] == pytest.approx(3.1)
