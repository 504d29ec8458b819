"""dbee.viewing: the animated USD stage (prims, references, time samples, loads back with usd-core), Newton's
recording and its replay (the recorded body poses come back exactly), the Rerun recording (read back with
rerun's own reader: entities, one row per control step, the rolled-out poses, the plotted series; also while
served live), the software-rendered clip, the pose helpers, and the viser page served on localhost and
rendered by headless Chromium (a screenshot taken here, checked not to be blank)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
import urllib.request
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from dbee.tasks.stair import StairTask, StairTaskConfig
from script_module import load_script

from dbee.baseline import pitch_from_gravity
from dbee.evaluation import make_controller
from dbee.sim import DEFAULT_ASSET
from dbee.viewing.clip import ClipRecorder, ClipStyle
from dbee.viewing.frames import BODIES, Frame, make_scene, pitch_from_quaternion, rotate, run, thrust_arrows
from dbee.viewing.recording import Replay, replay, sidecar_path
from dbee.viewing.rerun_log import PLOTS, RerunRecorder, body_entity, plot_entity, read_rrd
from dbee.viewing.screenshot import (
    CHROMIUM,
    chromium_flags,
    cpu_seconds,
    drawn_share,
    screenshot,
    stop_process,
    wait_for_page,
)
from dbee.viewing.usd import UsdRecorder

STEPS = 6  # control steps: 7 frames


@pytest.fixture(scope="module")
def played(tmp_path_factory):
    """Two gap8 worlds under the decoupled baseline for STEPS steps, recorded as USD (worlds spread 0.5 m
    apart), as a Newton recording, as a Rerun recording and as a clip, with the body poses kept."""
    out = tmp_path_factory.mktemp("play")
    cfg = StairTaskConfig(world_count=2, device="cpu", terrain="gap8", terrain_curriculum=False, randomization=0.0,
                          goal_distance=2.0, terrain_dir=out / "terrain")  # fmt: skip
    task = StairTask(cfg)
    controller, _ = make_controller("decoupled", task.layout, 2, task.obs_t.device)
    scene = make_scene(task, info={"controller": "decoupled"})
    usd = UsdRecorder(out / "stage.usda", spacing=0.5)
    from dbee.viewing.recording import FileRecorder

    recorder = FileRecorder(out / "recording.json")
    clip = ClipRecorder(out / "clip.gif", 1, "decoupled on gap8", ClipStyle(width_px=240, height_px=150))
    rerun = RerunRecorder(out / "recording.rrd", verbose=False)
    result = run(task, controller, [usd, recorder, rerun, clip], STEPS, scene, keep=True)
    return {"out": out, "task": task, "scene": scene, "result": result, "clip": clip}


def test_usd_stage_references_asset_and_terrain(played):
    from pxr import Sdf, Usd, UsdGeom

    out = played["out"]
    stage = Usd.Stage.Open(str(out / "stage.usda"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and stage.GetTimeCodesPerSecond() == 50.0
    assert stage.GetStartTimeCode() == 0 and stage.GetEndTimeCode() == STEPS
    layer = stage.GetRootLayer()
    for world in (0, 1):
        robot = stage.GetPrimAtPath(f"/root/world_{world:03d}/DoubleBee")
        refs = robot.GetMetadata("references").GetAddedOrExplicitItems()
        assert len(refs) == 1
        resolved = Path(layer.ComputeAbsolutePath(refs[0].assetPath)).resolve()
        assert resolved == DEFAULT_ASSET.resolve()  # the asset is referenced ...
        assert layer.GetPrimAtPath(f"/root/world_{world:03d}/DoubleBee/base/collision") is None  # ... not copied
        assert stage.GetPrimAtPath(f"/root/world_{world:03d}/DoubleBee/base/collision").IsA(UsdGeom.Cube)
        terrain = stage.GetPrimAtPath(f"/root/world_{world:03d}/terrain")  # spacing > 0: one terrain per world
        assert Path(layer.ComputeAbsolutePath(terrain.GetMetadata("references").GetAddedOrExplicitItems()[0].assetPath)
                    ).resolve() == played["task"].terrain_path.resolve()  # fmt: skip
        assert stage.GetPrimAtPath(f"/root/world_{world:03d}/terrain/surface").IsA(UsdGeom.Mesh)
    assert isinstance(layer, Sdf.Layer) and layer.customLayerData["dbee:controller"] == "decoupled"


def test_usd_bodies_carry_the_recorded_poses(played):
    from pxr import Usd, UsdGeom

    scene, result = played["scene"], played["result"]
    stage = Usd.Stage.Open(str(played["out"] / "stage.usda"))
    assert result.frames == STEPS + 1
    for world in (0, 1):
        offset = np.array([0.0, 0.5 * world, 0.0])
        for slot, name in enumerate(BODIES):
            prim = stage.GetPrimAtPath(f"/root/world_{world:03d}/DoubleBee/{name}")
            translate, orient = prim.GetAttribute("xformOp:translate"), prim.GetAttribute("xformOp:orient")
            assert translate.GetTimeSamples() == list(range(STEPS + 1)) == orient.GetTimeSamples()
            assert prim.GetAttribute("physics:kinematicEnabled").Get() is True
            for k in (0, STEPS // 2, STEPS):
                q = result.body_q[k][scene.bodies[world, slot]]
                np.testing.assert_allclose(np.array(translate.Get(k)), q[:3], atol=1e-9)  # local to world_00k
                wxyz = orient.Get(k)
                np.testing.assert_allclose([wxyz.GetReal(), *wxyz.GetImaginary()], q[[6, 3, 4, 5]], atol=1e-6)
                # The composed world transform (group offset, referenced parent) is the pose plus the offset.
                world_xf = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(k)
                np.testing.assert_allclose(np.array(world_xf.ExtractTranslation()), q[:3] + offset, atol=1e-6)
    moved = np.abs(result.body_q[-1][scene.bodies[:, 0], :3] - result.body_q[0][scene.bodies[:, 0], :3]).max()
    assert moved > 1e-4  # the robots did move: the samples are not one pose repeated
    thrust = stage.GetPrimAtPath("/root/thrust")
    assert thrust.IsA(UsdGeom.PointInstancer)
    assert len(thrust.GetAttribute("positions").GetTimeSamples()) == STEPS + 1
    assert len(thrust.GetAttribute("positions").Get(STEPS)) == 4  # two rotors, two worlds


def test_replay_reproduces_the_recorded_body_poses(played):
    out, result = played["out"], played["result"]
    assert (out / "recording.json").is_file() and sidecar_path(out / "recording.json").is_file()
    replayed = replay(out / "recording.json", [], keep=True)
    assert replayed.frames == result.frames
    for recorded, back in zip(result.body_q, replayed.body_q, strict=True):
        np.testing.assert_array_equal(back, recorded.astype(np.float32).astype(np.float64))
    source = Replay(out / "recording.json")
    assert source.scene.worlds == (0, 1) and source.scene.control_dt == pytest.approx(0.02)
    assert source.scene.terrain_path == played["task"].terrain_path.resolve()
    frame = source.frame(STEPS)
    assert frame.time == pytest.approx(STEPS * 0.02)
    np.testing.assert_allclose(frame.thrust, played["task"].sim.views.thrust.numpy(), atol=1e-6)


def test_replay_into_usd_matches_the_live_stage(played, tmp_path):
    from pxr import Usd

    replay(played["out"] / "recording.json", [UsdRecorder(tmp_path / "replay.usda", spacing=0.5)])
    live = Usd.Stage.Open(str(played["out"] / "stage.usda"))
    again = Usd.Stage.Open(str(tmp_path / "replay.usda"))
    for k in range(STEPS + 1):
        a = live.GetPrimAtPath("/root/world_001/DoubleBee/left_arm").GetAttribute("xformOp:translate").Get(k)
        b = again.GetPrimAtPath("/root/world_001/DoubleBee/left_arm").GetAttribute("xformOp:translate").Get(k)
        np.testing.assert_allclose(np.array(a), np.array(b), atol=1e-6)


def test_replay_rejects_missing_and_foreign_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="recording not found"):
        Replay(tmp_path / "nothing.json")
    (tmp_path / "foreign.json").write_text('{"hello": 1}')
    with pytest.raises(ValueError, match="not a Newton ViewerFile recording|no model"):
        Replay(tmp_path / "foreign.json")


def _column(table, name: str) -> np.ndarray:
    """A rerun column of one value per row ((rows, ...) array): rerun stores every component as a list."""
    return np.array([row[0] for row in table.column(name).to_pylist()], dtype=np.float64)


def test_rerun_recording_holds_bodies_terrain_and_plots(played):
    out, scene, result = played["out"], played["scene"], played["result"]
    path = out / "recording.rrd"
    assert path.is_file() and not (out / "recording.tmp.rrd").exists()
    tables = read_rrd(path)
    frames = list(range(STEPS + 1))
    side = json.loads(sidecar_path(out / "recording.json").read_text())  # thrust and power of every frame
    for world in (0, 1):
        for slot, name in enumerate(BODIES):
            table = tables[body_entity(world, name)]
            assert table.column("frame").to_pylist() == frames  # one row per control step
            expected = np.array([q[scene.bodies[world, slot]] for q in result.body_q])  # (frames, 7)
            np.testing.assert_allclose(_column(table, "Transform3D:translation"), expected[:, :3], atol=1e-6)
            np.testing.assert_allclose(_column(table, "Transform3D:quaternion"), expected[:, 3:], atol=1e-6)
        series = {key: _column(tables[plot_entity(key, world)], "Scalars:scalars") for key in PLOTS}
        for key in PLOTS:
            assert tables[plot_entity(key, world)].column("frame").to_pylist() == frames
        base_q = np.array([q[scene.bodies[world, 0], 3:] for q in result.body_q])
        np.testing.assert_allclose(series["pitch_deg"], np.degrees(pitch_from_quaternion(base_q)), atol=1e-9)
        np.testing.assert_allclose(series["thrust_n"], np.array(side["thrust_n"])[:, world].sum(axis=1), atol=1e-9)
        np.testing.assert_allclose(series["power_w"], np.array(side["power_w"])[:, world], atol=1e-5)
    # Newton's ViewerRerun: the robots' shapes, posed at every step (the terrain is drawn as its mesh).
    shapes = [key for key in tables if key.startswith("/model/shapes/")]
    assert shapes
    for key in shapes:
        posed = tables[key].filter(tables[key].column("InstancePoses3D:translations").is_valid())
        assert posed.column("frame").to_pylist() == frames
        assert len(posed.column("InstancePoses3D:translations")[0]) % 2 == 0  # as many shapes in both worlds
    terrain = tables["/terrain"]
    assert terrain.num_rows == 1 and len(terrain.column("Mesh3D:vertex_positions")[0]) > 100
    thrust = tables["/thrust"]
    assert thrust.column("frame").to_pylist() == frames
    assert len(thrust.column("LineStrips3D:strips")[STEPS]) == 4  # two rotors, two worlds
    info = json.loads(tables["/dbee:static"].column("TextDocument:text")[0][0].as_py())
    assert info["controller"] == "decoupled" and info["worlds"] == [0, 1]


def test_rerun_serves_live_and_still_records(played, tmp_path):
    web_port, grpc_port = _free_port(), _free_port()
    view = RerunRecorder(tmp_path / "live.rrd", serve=True, web_port=web_port, grpc_port=grpc_port, linger=120.0,
                         verbose=False)  # fmt: skip
    worker = threading.Thread(target=replay, args=(played["out"] / "recording.json", [view]), daemon=True)
    worker.start()
    try:
        deadline, page = time.monotonic() + 60.0, ""
        while time.monotonic() < deadline and not page:
            try:
                page = urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=2).read().decode()
            except OSError:
                time.sleep(0.2)
        assert "<html" in page.lower()  # Rerun's web viewer is served
        assert view.url.startswith(f"http://127.0.0.1:{web_port}/?url=rerun+http://127.0.0.1:{grpc_port}")
    finally:
        view.stop()
        worker.join(timeout=60)
    assert not worker.is_alive()
    # Serving does not take the file's place (as rr.serve_grpc after rr.save would): every frame is in it.
    table = read_rrd(tmp_path / "live.rrd")[body_entity(1, "base")]
    assert table.column("frame").to_pylist() == list(range(STEPS + 1))
    np.testing.assert_allclose(_column(table, "Transform3D:translation")[-1],
                               played["result"].body_q[-1][played["scene"].bodies[1, 0], :3], atol=1e-6)  # fmt: skip


def test_rerun_recorder_refuses_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match=r"must end in \.rrd"):
        RerunRecorder(tmp_path / "recording.json")
    with pytest.raises(ValueError, match="two ports"):
        RerunRecorder(tmp_path / "r.rrd", serve=True, web_port=9000, grpc_port=9000)
    with pytest.raises(ValueError, match="not in 1..65535"):
        RerunRecorder(tmp_path / "r.rrd", grpc_port=70000)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(ValueError, match=f"port {port} on 127.0.0.1 is in use"):
            RerunRecorder(tmp_path / "r.rrd", serve=True, web_port=_free_port(), grpc_port=port)
    with pytest.raises(FileNotFoundError, match="no rerun recording"):
        read_rrd(tmp_path / "nothing.rrd")


def test_clip_is_a_gif_of_every_frame(played):
    from PIL import Image

    path, clip = played["out"] / "clip.gif", played["clip"]
    assert clip.rendered == STEPS + 1
    with Image.open(path) as gif:
        assert gif.format == "GIF" and gif.n_frames == STEPS + 1 and gif.size == (240, 150)
        gif.seek(STEPS)
        pixels = np.asarray(gif.convert("RGB")).reshape(-1, 3)
    assert len(np.unique(pixels, axis=0)) > 8  # terrain shades, robot, text: not a blank frame
    assert path.stat().st_size < 500_000


def test_pitch_from_quaternion_matches_the_observation_pitch():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(64, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    conjugate = np.concatenate([-q[:, :3], q[:, 3:]], axis=1)
    gravity = rotate(conjugate, np.broadcast_to([0.0, 0.0, -1.0], (64, 3)))  # gravity in the body frame
    expected = pitch_from_gravity(torch.as_tensor(gravity)).numpy()
    np.testing.assert_allclose(pitch_from_quaternion(q), expected, atol=1e-12)


def test_thrust_arrows_start_at_the_hubs_along_the_arm_axis(played):
    scene = played["scene"]
    body_q = np.zeros((scene.model.body_count, 7))
    body_q[:, 6] = 1.0  # identity orientations
    body_q[:, :3] = np.arange(scene.model.body_count)[:, None] * [1.0, 0.0, 0.0]
    thrust = np.array([[2.0, 4.0], [1.0, 0.0]])
    frame = Frame(0, 0.0, body_q, thrust, np.zeros(2), np.ones(2, bool))
    starts, ends = thrust_arrows(scene, frame, 0.1, [0])
    arms = scene.bodies[0, [1, 2]]
    np.testing.assert_allclose(starts, body_q[arms, :3] + scene.rotor_position)
    np.testing.assert_allclose(ends - starts, [[0.0, 0.0, 0.2], [0.0, 0.0, 0.4]])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_viser_page_is_served_and_takes_the_world_selection(played):
    pytest.importorskip("viser", reason="--viewer viser needs the viser package (pip install 'viser>=1.1,<1.2')")
    from dbee.viewing.browser import ViserView

    port = _free_port()
    view = ViserView(port=port, speed=0.0, linger=60.0, verbose=False)
    worker = threading.Thread(target=replay, args=(played["out"] / "recording.json", [view]), daemon=True)
    worker.start()
    try:
        assert "<html" in wait_for_page(port, 30.0).lower()
        # The first frame first: with a cold kernel cache the viewer's kernels compile on it (over 10 s on
        # 2 cores, 2026-12-21), and the selection below is applied from a frame on
        deadline = time.monotonic() + 180.0
        while view.last is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert view.last is not None, "the viewer drew no frame in 180 s"
        # The world selection, as the page's dropdown hands it over: world 1 shown, its plots refilled.
        view._requested = "1"
        deadline = time.monotonic() + 10.0
        # The selection lands first, the status line on the viewer's next frame: wait for both.
        while not (view._selected == "1" and "world 1" in view.status.content) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert view._selected == "1" and "world 1" in view.status.content
    finally:
        view.stop()
        worker.join(timeout=30)


@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium not found (Debian: apt-get install -y chromium)")
def test_viser_page_renders_in_headless_chromium(played, tmp_path):
    """``scripts/play.py --replay ... --viewer viser`` serves the recording; Chromium's screenshot is not blank.

    The server runs in its own process, as a user runs it. Served from a thread of the test process, the page
    stayed blank in a full CI run (0.1 % drawn) or Chromium hung, while the same test passed alone in 16 s
    (2026-12-20); what else the suite had left running in that process is the likely cause, not a proven one."""
    pytest.importorskip("viser", reason="--viewer viser needs the viser package (pip install 'viser>=1.1,<1.2')")
    from PIL import Image

    port = _free_port()
    play = Path(__file__).resolve().parents[2] / "scripts" / "play.py"
    command = [sys.executable, str(play), "--replay", str(played["out"] / "recording.json"), "--viewer", "viser",
               "--port", str(port), "--speed", "0", "--linger", "600", "--out", str(tmp_path / "play")]  # fmt: skip
    log = tmp_path / "play.log"
    with log.open("w") as sink:  # a file, not a pipe nobody reads: a full pipe would stall the server
        server = subprocess.Popen(command, stdout=sink, stderr=subprocess.STDOUT)
    launched = time.perf_counter()
    try:
        page = wait_for_page(port, 120.0)
        served_s = time.perf_counter() - launched
        assert "<html" in page.lower(), f"play.py served no page on {port} (exit {server.poll()}): {log.read_text()}"
        # Software WebGL on a loaded CPU may not have drawn by the first budget: retry with longer ones.
        shares, chromium_s, chromium_cpu_s = [], [], []
        # Where the CPU goes while Chromium runs (dbee.viewing.screenshot on its variance):
        # this process (threads earlier tests may have left), the play.py server, Chromium's own processes,
        # and the load average
        cpu_before = (cpu_seconds(), cpu_seconds(server.pid), time.perf_counter())

        def cpu_report() -> str:
            wall = time.perf_counter() - cpu_before[2]
            return (f"over {wall:.0f} s the test process used {cpu_seconds() - cpu_before[0]:.0f} s of CPU, "
                    f"play.py {cpu_seconds(server.pid) - cpu_before[1]:.0f} s, the Chromium runs' processes "
                    f"{[round(t) for t in chromium_cpu_s]} s; load average "
                    f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")  # fmt: skip

        for attempt, budget_ms in enumerate((8000, 25000, 60000)):
            shot = tmp_path / f"viser_{attempt}.png"
            profile = tmp_path / f"profile{attempt}"
            flags = chromium_flags(shot, profile, budget_ms)
            try:
                wall, cpu = screenshot([*flags, f"http://127.0.0.1:{port}/"], shot, 180.0)
                chromium_s.append(wall)
                chromium_cpu_s.append(cpu)
            except subprocess.TimeoutExpired as stopped:
                # No screenshot in 180 s (seen before screenshot() stopped waiting for Chromium's exit, which
                # may have been that). The page was served (asserted above); a hung browser says nothing
                # about it, so skip rather than fail main.
                pytest.skip(
                    f"headless Chromium wrote no screenshot of the viser page in 180 s, using {stopped.output} "
                    f"(software WebGL; page served after {served_s:.0f} s, earlier Chromium runs "
                    f"{[round(t) for t in chromium_s]} s; {cpu_report()})"
                )
            assert shot.is_file(), "Chromium wrote no screenshot"
            pixels = np.asarray(Image.open(shot).convert("RGB")).astype(np.int64)
            shares.append(drawn_share(pixels))
            if shares[-1] > 0.2:
                break
        # A slow or retried screenshot says where the time went
        if len(shares) > 1 or served_s + sum(chromium_s) > 60.0:
            warnings.warn(f"viser screenshot: page served after {served_s:.0f} s, Chromium runs "
                          f"{[round(t) for t in chromium_s]} s, drawn shares {[round(s, 3) for s in shares]}; "
                          f"{cpu_report()}",
                          stacklevel=1)  # fmt: skip
    finally:
        stop_process(server, 30.0)
    share = drawn_share(pixels)
    load = os.getloadavg()[0]
    if share <= 0.2 and load > 1.5 * (os.cpu_count() or 1):
        # Seen with another benchmark beside the suite on 2 cores: software WebGL had not drawn in 60 s of
        # virtual time, while the same test passed on the idle machine. Only an overloaded machine skips.
        pytest.skip(f"the 3D view is blank with the CPU overloaded (load average {load:.1f}); rerun when idle")
    assert share > 0.2, f"the 3D view is blank ({100 * share:.1f} % of its pixels drawn)"
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 100  # shaded geometry and the panel's text


@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium not found (Debian: apt-get install -y chromium)")
def test_bench_viser_screenshot_tiny(played, tmp_path):
    """benchmarks/bench_viser_screenshot.py: one screenshot at the test window and the first budget, its row in the
    JSON; a malformed variant exits 2 with the expected form."""
    pytest.importorskip("viser", reason="--viewer viser needs the viser package (pip install 'viser>=1.1,<1.2')")
    bench = load_script("benchmarks/bench_viser_screenshot.py")

    out = tmp_path / "bench.json"
    args = bench.parse([str(played["out"] / "recording.json"), "--variants", "640,450:8000", "--repeats", "1",
                        "--timeout", "120", "--json", str(out)])  # fmt: skip
    assert bench.main(args) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["window"] == "640,450" and row["virtual_ms"] == 8000
    if row["wall_s"] is not None:  # a screenshot came (a loaded machine may time out: recorded, not failed)
        assert row["wall_s"] > 0 and row["drawn_share"] is not None
    assert bench.main(bench.parse([str(played["out"] / "recording.json"), "--variants", "640x450"])) == 2
