"""The deployment entry points end to end on tiny budgets: export_policy (and its errors), deploy.py in
real time against a simulated vehicle on a test stand (dry run: nothing sent), hil_demo on the gap."""

from __future__ import annotations

import json
import re
import sys
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests" / "dbee" / "deploy"))

from script_module import load_script  # noqa: E402
from test_hil import untrained_checkpoint  # noqa: E402

from dbee.deploy.hil import free_udp_port  # noqa: E402
from dbee.deploy.link import MonotonicClock  # noqa: E402
from dbee.deploy.sim_vehicle import STREAMS, SimVehicle, VehicleConfig  # noqa: E402
from dbee.deploy.vehicle_backend import StaticBackend  # noqa: E402

deploy = load_script("scripts/deploy.py")
export_policy = load_script("scripts/export_policy.py")
hil_demo = load_script("scripts/hil_demo.py")


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    root = tmp_path_factory.mktemp("scripts")
    untrained_checkpoint(root / "checkpoint.pt")
    args = export_policy.parse([str(root / "checkpoint.pt"), "--out", str(root / "deploy"), "--recorded", "40",
                                "--random", "200"])  # fmt: skip
    assert export_policy.main(args) == 0
    return root / "deploy" / "policy.onnx"


def test_the_one_loader_runs_an_exported_policy_in_the_task(policy):
    """dbee.evaluation.make_controller takes an exported policy.onnx as it takes a policy.pt (what play.py and
    render_clip.py run); the MAVLink runtime's loader takes it too, as its own kind of controller."""
    import torch

    from dbee.deploy.policy import OnnxPolicy, load_runtime_controller
    from dbee.evaluation import make_controller
    from dbee.observation import ObservationLayout

    layout = ObservationLayout()
    controller, described = make_controller(str(policy), layout, 2, "cpu")
    assert described["name"] == "onnx" and described["path"] == str(policy.resolve())
    action = controller(torch.zeros(2, layout.size))
    assert action.shape == (2, 6) and torch.isfinite(action).all()
    assert isinstance(load_runtime_controller(str(policy)), OnnxPolicy)
    with pytest.raises(ValueError, match="ONNX policy not found"):
        make_controller(str(policy.with_name("none.onnx")), layout, 2, "cpu")


def test_export_policy_rejects_a_non_checkpoint(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_text("hello")
    assert export_policy.main(export_policy.parse([str(bad), "--out", str(tmp_path / "x")])) == 2
    assert "not a torch checkpoint" in capsys.readouterr().err


def test_deploy_dry_run_in_real_time(policy, tmp_path, capsys):
    port = free_udp_port()
    cfg = VehicleConfig(connect=f"udpout:127.0.0.1:{port}")
    cfg.rates_hz.update({name: 50.0 for name in STREAMS})  # a dry run requests nothing: the SRn rates apply
    vehicle = SimVehicle(cfg, StaticBackend(), MonotonicClock())
    stop = threading.Event()
    thread = threading.Thread(target=vehicle.serve, kwargs={"stop": stop.is_set}, daemon=True)
    thread.start()
    try:
        args = deploy.parse(["--policy", str(policy), "--connect", f"udpin:127.0.0.1:{port}", "--dry-run",
                             "--duration", "2", "--log-dir", str(tmp_path), "--quiet", "--wait", "10"])  # fmt: skip
        assert deploy.main(args) == 0
    finally:
        stop.set()
        thread.join(5)
        vehicle.close()
    out = capsys.readouterr().out
    assert "period jitter p50" in out and "dry run" in out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["counts"]["sent"] == 0 and summary["timing"]["cycles"] > 50
    assert not [k for k in vehicle.counts if k.startswith("rx_")]  # nothing reached the vehicle
    assert (tmp_path / "runtime.tlog").is_file() and (tmp_path / "runtime.csv").is_file()


def test_deploy_reports_missing_policy(tmp_path, capsys):
    args = deploy.parse(["--policy", str(tmp_path / "none.onnx"), "--log-dir", str(tmp_path), "--wait", "0"])
    assert deploy.main(args) == 2
    assert "policy.json" in capsys.readouterr().err


@pytest.mark.parametrize(
    "damage, name, says",
    [("garbage", "policy.onnx", "onnxruntime cannot load it"), ("syntax", "policy.json", "not valid JSON (line"),
     ("field", "policy.json", "no field 'sensing'")],
)  # fmt: skip
def test_deploy_names_a_damaged_policy_file(policy, tmp_path, capsys, damage, name, says):
    """A garbage policy.onnx ended in onnxruntime's protobuf traceback, a malformed policy.json in an error
    without the file's name (or a KeyError traceback): one line naming the file, exit 2, before connecting."""
    onnx, contract = tmp_path / "policy.onnx", tmp_path / "policy.json"
    onnx.write_bytes(policy.read_bytes())
    text = policy.with_name("policy.json").read_text()
    if damage == "garbage":
        onnx.write_bytes(bytes(range(256)) * 4)
        text_out = text
    elif damage == "syntax":
        text_out = text[:200]  # cut inside an object
    else:
        data = json.loads(text)
        del data["observation"]["sensing"]
        text_out = json.dumps(data)
    contract.write_text(text_out)
    args = deploy.parse(["--policy", str(onnx), "--dry-run", "--log-dir", str(tmp_path / "log"), "--wait", "0",
                         "--quiet"])  # fmt: skip
    assert deploy.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {tmp_path / name}: ") and says in err and err.count("\n") == 1, err


def test_hil_demo_writes_summary_and_figure(policy, tmp_path):
    args = hil_demo.parse(["--policy", str(policy), "--out", str(tmp_path), "--controllers", "policy,decouple1",
                           "--duration", "1.6", "--stair-distance", "0.4", "--physics-dt", "0.002",
                           "--quiet"])  # fmt: skip
    assert hil_demo.main(args) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    for name in ("rl", "decouple_1"):
        m = summary["controllers"][name]
        assert {"energy_j", "power_w_mean", "success", "pitch_deg_mean", "pitch_deg_std", "pwm_mean"} <= set(m)
    assert (tmp_path / "comparison.png").stat().st_size > 10_000
    assert hil_demo.main(hil_demo.parse(["--out", str(tmp_path), "--controllers", "policy"])) == 2


def _served_vehicle(port: int):
    vehicle = SimVehicle(VehicleConfig(connect=f"udpout:127.0.0.1:{port}"), StaticBackend(), MonotonicClock())
    stop = threading.Event()
    thread = threading.Thread(target=vehicle.serve, kwargs={"stop": stop.is_set}, daemon=True)
    thread.start()
    return vehicle, stop, thread


def test_runtime_tlog_has_no_sequence_gaps(tmp_path, capsys):
    """pymavlink's mavloss on runtime.tlog, as a user runs it: the per-cycle DEBUG_FLOAT_ARRAY records have their
    own source (255/155) and sequence. Before issue 39 they carried seq 0 under the runtime's own 255/191 and
    mavloss reported 99.4 % loss."""
    import subprocess

    from pymavlink import mavutil

    port = free_udp_port()
    vehicle, stop, thread = _served_vehicle(port)
    try:
        args = deploy.parse(["--policy", "decouple1", "--connect", f"udpin:127.0.0.1:{port}", "--duration", "2",
                             "--log-dir", str(tmp_path), "--quiet", "--wait", "10"])  # fmt: skip
        assert deploy.main(args) == 0
    finally:
        stop.set()
        thread.join(5)
        vehicle.close()
    capsys.readouterr()
    tlog = tmp_path / "runtime.tlog"
    sources = set()
    log = mavutil.mavlink_connection(str(tlog))
    while (msg := log.recv_msg()) is not None:
        sources.add((msg.get_srcSystem(), msg.get_srcComponent(), msg.get_type() == "DEBUG_FLOAT_ARRAY"))
    assert {(255, 191, False), (255, 155, True), (1, 1, False)} <= sources and (255, 191, True) not in sources
    tool = Path(sys.executable).with_name("mavloss.py")
    report = subprocess.run([sys.executable, str(tool), str(tlog)], capture_output=True, text=True, timeout=60).stdout
    total = re.search(r"Total: (\d+) packets, (\d+) lost", report)
    assert total and int(total[1]) > 500 and int(total[2]) == 0, report


def _start(command: list[str], marker: str, timeout_s: float = 120.0):
    """A subprocess, returned once it has printed a line containing ``marker`` (it is then serving)."""
    import subprocess

    process = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        lines.append(line)
        if marker in line:
            return process, lines
        if not line and process.poll() is not None:
            break
    process.kill()
    pytest.fail(f"{command[1:3]} did not print {marker!r} within {timeout_s} s: {''.join(lines)[-2000:]}")


def test_sigterm_closes_logs_and_writes_the_summary(tmp_path):
    """scripts/deploy.py and the vehicle CLI stopped by SIGTERM (kill, systemd, docker stop) as by Ctrl-C: the
    logs renamed from .part, summary.json written, exit 0. Before issue 39 both died at once and left only
    runtime.tlog.part, runtime.csv.part and vehicle.tlog.part."""
    import signal

    port = free_udp_port()
    vehicle, _ = _start([sys.executable, "-m", "dbee.deploy.vehicle_cli", "--backend", "static", "--connect",
                         f"udpout:127.0.0.1:{port}", "--tlog", str(tmp_path / "vehicle.tlog")],
                        "simulated vehicle")  # fmt: skip
    try:
        runtime, _ = _start([sys.executable, "scripts/deploy.py", "--policy", "decouple1", "--connect",
                             f"udpin:127.0.0.1:{port}", "--log-dir", str(tmp_path), "--quiet", "--wait", "60"],
                            "autopilot 1/1")  # fmt: skip
        time.sleep(1.0)  # a few dozen cycles
        for process in (runtime, vehicle):
            process.send_signal(signal.SIGTERM)
        outputs = [p.communicate(timeout=60)[0] for p in (runtime, vehicle)]
    finally:
        vehicle.kill()
    assert [p.returncode for p in (runtime, vehicle)] == [0, 0], outputs
    assert "interrupted: sending neutral commands" in outputs[0] and "vehicle stopped at" in outputs[1]
    assert not list(tmp_path.glob("*.part"))
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["timing"]["cycles"] > 10 and summary["files"]["tlog"].endswith("runtime.tlog")
    for name in ("runtime.tlog", "runtime.csv", "vehicle.tlog"):
        assert (tmp_path / name).stat().st_size > 1000, name
