"""Smoke runs of the entry points: each one end to end on a tiny budget, checking what it writes."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from script_module import load_script

REPO = Path(__file__).resolve().parents[2]
ASSET = REPO / "assets" / "doublebee" / "doublebee.usda"
FIVE_INCH = REPO / "assets" / "doublebee_5in" / "doublebee_5in.usda"

bench_sim = load_script("benchmarks/bench_sim.py")
build_asset = load_script("scripts/build_asset.py")
demo = load_script("scripts/demo.py")
edit_asset = load_script("scripts/edit_asset.py")

# A decimal number with a point or an exponent: the fitted coefficients' digits below ~1e-12 relative depend on
# the CPU's LAPACK build (two machines differed by up to 2e-13 relative on 2026-12-20), so those compare with rtol.
FLOAT = re.compile(r"-?\d+\.\d*(?:[eE][-+]?\d+)?|-?\d+[eE][-+]?\d+")


def assert_same_usda(built: Path, shipped: Path, rtol: float = 1.0e-9) -> None:
    """Equal text, except floats equal within ``rtol``; names the first line that differs."""
    built_lines, shipped_lines = built.read_text().splitlines(), shipped.read_text().splitlines()
    assert len(built_lines) == len(shipped_lines), f"{shipped} is stale (line count; rerun scripts/build_asset.py)"
    for number, (a, b) in enumerate(zip(built_lines, shipped_lines, strict=True), 1):
        same = FLOAT.sub("#", a) == FLOAT.sub("#", b)
        if same:
            x, y = (np.array([float(v) for v in FLOAT.findall(line)]) for line in (a, b))
            same = np.allclose(x, y, rtol=rtol, atol=0.0)
        assert same, (
            f"{shipped} is stale at line {number} (rerun scripts/build_asset.py):\n  built:   {a}\n  shipped: {b}"
        )


@pytest.fixture(scope="module")
def reference_tables() -> Path:
    """The paper's PWM2TE.csv and RPM2POWER.csv (SPEC §6) below the data folder; skips when absent."""
    from dbee.calibration import DATA_ENV, REFERENCE_TABLES, data_dir

    path = data_dir() / REFERENCE_TABLES
    if not (path / "PWM2TE.csv").is_file() or not (path / "RPM2POWER.csv").is_file():
        pytest.skip(f"the paper's tables PWM2TE.csv and RPM2POWER.csv not found at {path}; set {DATA_ENV}")
    return path


def test_build_asset_reproduces_the_shipped_asset(reference_tables, tmp_path):
    """The committed asset is exactly what build_asset makes from the description and the paper's tables."""
    out = tmp_path / "doublebee.usda"
    report = build_asset.main(build_asset.Args(out=out, tables=reference_tables))
    assert report["rotor_table"] == str(reference_tables / "PWM2TE.csv")
    assert report["total_mass_kg"] == pytest.approx(3.2182, rel=1e-6)
    assert report["com_height_m"] == pytest.approx(0.14, abs=1e-4) and report["rotor_height_m"] == pytest.approx(0.44)
    # The paper's 3.2182 kg robot on PWM2TE.csv (6S): hover 1578.5 us on ~717 W for both rotors, T/W 2.10 at
    # 2000 us (the paper's map) and 1.16 at 1650 us (the reference code's hybrid_mode map, SPEC §6).
    assert report["hover_pwm_us"] == pytest.approx(1578.5, abs=0.5)
    assert report["hover_power_total_W"] == pytest.approx(717.0, abs=2.0)
    assert report["thrust_to_weight"]["paper_2000us"] == pytest.approx(2.10, abs=0.005)
    assert report["thrust_to_weight"]["hybrid_mode_1650us"] == pytest.approx(1.16, abs=0.005)
    assert report["wheel_power_held_above_rpm"] == 300.0
    assert_same_usda(out, ASSET)


def test_edit_asset_list_and_set(tmp_path, capsys):
    base = tmp_path / "base.usda"
    shutil.copy(ASSET, base)
    before = base.read_bytes()
    assert edit_asset.main(edit_asset.parse([str(base), "--list"])) == 0
    listed = capsys.readouterr().out
    assert "/DoubleBee/left_arm.dbee:rotor:thrustPolynomial" in listed and "[N]" in listed
    out = tmp_path / "heavy.usda"
    args = edit_asset.parse([str(base), "--set", "base.physics:mass=0.31", "--out", str(out)])
    assert edit_asset.main(args) == 0
    assert base.read_bytes() == before
    assert "0.31" in out.read_text() and "over" in out.read_text()


def test_edit_asset_rejects_bad_value(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            str(REPO / "scripts" / "edit_asset.py"),
            str(ASSET),
            "--set",
            "base.physics:mass=-1",
            "--out",
            str(tmp_path / "bad.usda"),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2
    assert "physics:mass" in result.stderr and "positive" in result.stderr
    assert not (tmp_path / "bad.usda").exists()


def test_demo_tiny_run(tmp_path):
    cfg = demo.parse(["--duration", "0.2", "--out", str(tmp_path)])
    report = demo.main(cfg)
    assert (tmp_path / "demo.png").stat().st_size > 10_000
    saved = json.loads((tmp_path / "demo.json").read_text())
    assert saved["config"]["duration"] == 0.2
    # The drive world moved forward, the hover world spent more energy than the ground worlds.
    assert report["worlds"]["drive"]["position_m"][0] > 0.01
    assert report["worlds"]["hover"]["energy_J"] > report["worlds"]["drive"]["energy_J"]


@pytest.mark.parametrize("solver", ["mujoco"])
def test_bench_sim_tiny(tmp_path, solver):
    out = tmp_path / "bench.json"
    args = bench_sim.parse(
        [
            "--device",
            "cpu",
            "--worlds",
            "2",
            "--solvers",
            solver,
            "--control-steps",
            "1",
            "--grad-worlds",
            "--json",
            str(out),
        ]
    )
    result = bench_sim.main(args)
    row = result["forward"][0]
    assert "error" not in row, row
    assert row["world_control_steps_per_s"] > 0 and row["worlds"] == 2
    saved = json.loads(out.read_text())
    assert saved["forward"][0]["solver"] == solver and saved["complete"]


def test_bench_sim_keeps_its_rows_when_cut_off(tmp_path, monkeypatch):
    """A run stopped mid-way (a time limit's signal) leaves the rows it measured on disk, marked incomplete."""
    out = tmp_path / "bench.json"

    def cut_off(*_):
        raise KeyboardInterrupt

    monkeypatch.setattr(bench_sim, "gradient_case", cut_off)
    args = bench_sim.parse(["--device", "cpu", "--worlds", "2", "--solvers", "mujoco", "--control-steps", "1",
                            "--grad-worlds", "2", "--json", str(out)])  # fmt: skip
    with pytest.raises(KeyboardInterrupt):
        bench_sim.main(args)
    saved = json.loads(out.read_text())
    assert len(saved["forward"]) == 1 and saved["gradient"] == [] and not saved["complete"]


def test_bench_sim_gradient_rows_only(tmp_path, monkeypatch):
    """``--worlds`` with no value: no forward case runs, and the report holds only the gradient table."""
    row = {"solver": "semi_implicit", "physics_dt": 5e-5, "worlds": 2, "horizon_physics_steps": 400,
           "forward_s": 1.0, "forward_backward_s": 1.5, "gpu_mem_MiB": None}  # fmt: skip
    monkeypatch.setattr(bench_sim, "forward_case", lambda *_: pytest.fail("--worlds with no value ran a forward case"))
    monkeypatch.setattr(bench_sim, "gradient_case", lambda worlds, args: dict(row, worlds=worlds))
    args = bench_sim.parse(["--device", "cpu", "--worlds", "--grad-worlds", "2", "--json", str(tmp_path / "b.json")])
    assert args.worlds == ()
    result = bench_sim.main(args)
    assert result["forward"] == [] and [r["worlds"] for r in result["gradient"]] == [2] and result["complete"]
    table = bench_sim.to_markdown(result)
    assert "| graph |" not in table and "| semi_implicit | 5e-05 | 2 | 400 |" in table


def test_compare_solvers_tiny(tmp_path):
    compare_solvers = load_script("benchmarks/compare_solvers.py")

    out = tmp_path / "compare.json"
    args = compare_solvers.parse(
        [
            "--json",
            str(out),
            "--drive-steps",
            "4",
            "--forward",
            "mujoco:2e-3",
            "--gradient",
            "semi_implicit:5e-5",
            "--gradient-horizons",
            "1",
            # The solver decision's robot, which rests on its wheels and whose PI loop is unsaturated at 20 rad/s:
            # the paper's 0.51 N*m wheels hit their 17 N*m/s slew limit at any reference above kp^-1 * 0.34 N*m
            # = 2.3 rad/s within a step, so its travel is the same for 19.5 and 20.5 rad/s (a zero difference).
            "--asset",
            str(FIVE_INCH),
        ]
    )
    result = compare_solvers.main(args)
    forward, gradient = result["forward"][0], result["gradient"][0]
    assert forward["finite"] and forward["x_1s_m"] > 0.0  # 80 ms of driving moved the robot forward
    assert np.isfinite(gradient["tape_gradient"]) and gradient["fd_gradient"] > 0.0
    config = json.loads(out.read_text())["config"]
    assert config["drive_steps"] == 4 and config["asset"] == str(FIVE_INCH)


def test_gpu_kernels_packs_cuda_binaries_under_the_names_a_cuda_load_looks_for(tmp_path):
    """tools/gpu/gpu_kernels.py on one small module: NVRTC needs no GPU, and the packed folder carries the
    module's hash as this process computes it, which a CUDA load on the lent machine computes the same way."""
    import tarfile

    import warp as wp
    from dbee.kernels import goal
    from warp._src.context import runtime

    wp.init()
    if 90 not in runtime.nvrtc_supported_archs:
        pytest.skip("this Warp build has no NVRTC for sm_90 (a build without CUDA, e.g. macOS): nothing to test")
    done = subprocess.run(
        [sys.executable, str(REPO / "tools" / "gpu" / "gpu_kernels.py"), "--out", str(tmp_path), "--modules",
         goal.__name__],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert "1 of 1 modules for sm_90" in done.stdout
    identifier = wp.get_module(goal.__name__).get_module_identifier()
    with tarfile.open(tmp_path / "kernels.tar.xz") as archive:
        names = {Path(name).name: archive.extractfile(name).read() for name in archive.getnames()}
    assert set(names) == {f"{identifier}.sm90.cubin", f"{identifier}.sm75.ptx", f"{identifier}.meta"}
    assert names[f"{identifier}.sm90.cubin"].startswith(b"\x7fELF")
    assert b".target sm_75" in names[f"{identifier}.sm75.ptx"]
