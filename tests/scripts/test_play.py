"""scripts/play.py and scripts/render_clip.py end to end: a USD stage, a Newton recording and a Rerun recording
written from a short run, the Newton recording replayed into a USD stage with the same poses, a clip rendered,
and bad arguments refused with exit status 2 and a message."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from script_module import load_script

REPO = Path(__file__).resolve().parents[2]

play = load_script("scripts/play.py")
render_clip = load_script("scripts/render_clip.py")

STEPS = 4


def play_args(out: Path, *extra: str) -> play.PlayArgs:
    return play.parse_args(["--terrain", "gap8", "--max-steps", str(STEPS), "--out", str(out), *extra])


def test_play_writes_an_animated_usd_stage(tmp_path):
    from pxr import Usd

    assert play.main(play_args(tmp_path, "decoupled", "--viewer", "usd", "--worlds", "2", "--world", "1")) == 0
    stage = Usd.Stage.Open(str(tmp_path / "stage.usda"))
    assert stage.GetPrimAtPath("/root/world_001/DoubleBee/base").IsValid()
    assert not stage.GetPrimAtPath("/root/world_000").IsValid()  # --world 1: that world only
    assert stage.GetPrimAtPath("/root/terrain/surface").IsValid()  # one shared terrain, referenced
    samples = stage.GetPrimAtPath("/root/world_001/DoubleBee/base").GetAttribute("xformOp:translate").GetTimeSamples()
    assert samples == list(range(STEPS + 1))
    report = json.loads((tmp_path / "play.json").read_text())
    assert report["frames"] == STEPS + 1 and report["controller"]["name"] == "decoupled"
    assert report["output"] == str((tmp_path / "stage.usda").resolve())
    assert not list(tmp_path.glob("*.tmp*"))  # written atomically: no temporary left behind


def test_play_records_a_file_that_replays_into_usd(tmp_path):
    from pxr import Usd

    from dbee.viewing.recording import Replay

    recorded = tmp_path / "recorded"
    assert play.main(play_args(recorded, "decoupled", "--viewer", "file")) == 0
    recording = recorded / "recording.json"
    assert recording.is_file() and (recorded / "recording.dbee.json").is_file()
    replayed = tmp_path / "replayed"
    argv = ["--replay", str(recording), "--viewer", "usd", "--out", str(replayed)]
    assert play.main(play.parse_args(argv)) == 0
    stage = Usd.Stage.Open(str(replayed / "stage.usda"))
    source = Replay(recording)
    base = source.scene.bodies[0, 0]
    attribute = stage.GetPrimAtPath("/root/world_000/DoubleBee/base").GetAttribute("xformOp:translate")
    assert attribute.GetTimeSamples() == list(range(source.frame_count))
    for k in range(source.frame_count):
        np.testing.assert_allclose(np.array(attribute.Get(k)), source.frame(k).body_q[base, :3], atol=1e-9)


def test_play_writes_a_rerun_recording(tmp_path):
    from dbee.viewing.rerun_log import body_entity, plot_entity, read_rrd

    assert play.main(play_args(tmp_path, "decoupled", "--viewer", "rerun")) == 0
    report = json.loads((tmp_path / "play.json").read_text())
    assert report["output"] == str((tmp_path / "recording.rrd").resolve()) and report["frames"] == STEPS + 1
    tables = read_rrd(tmp_path / "recording.rrd")
    for entity in (body_entity(0, "base"), plot_entity("power_w", 0), "/thrust"):
        assert tables[entity].column("frame").to_pylist() == list(range(STEPS + 1))
    assert "/terrain" in tables and not list(tmp_path.glob("*.tmp*"))


def test_render_clip_writes_a_gif(tmp_path):
    from PIL import Image

    out = tmp_path / "clip.gif"
    argv = [
        "decoupled",
        "--terrain",
        "gap8",
        "--max-steps",
        "3",
        "--width",
        "160",
        "--height",
        "100",
        "--out",
        str(out),
    ]
    assert render_clip.main(render_clip.parse_args(argv)) == 0
    with Image.open(out) as gif:
        assert gif.n_frames == 4 and gif.size == (160, 100)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        ([], "give a CONTROLLER"),
        (["decoupled", "--viewer", "gl"], "choose one of ('usd', 'file', 'viser', 'rerun')"),
        (["decoupled", "--rerun-serve"], "--rerun-serve goes with --viewer rerun"),
        (["decoupled", "--viewer", "rerun", "--rerun-serve", "--port", "9876"], "--port and --grpc-port must differ"),
        (["decoupled", "--terrain", "moon"], "--terrain 'moon'"),
        (["decoupled", "--world", "3"], "--world 3"),
        (["decoupled", "--worlds", "0"], "at least 1"),
        (["no/such/policy.pt"], "no such policy file"),
        (["--replay", "no/such/recording.json"], "recording not found"),
        (["decoupled", "--replay", "x.json"], "not both"),
    ],
)
def test_play_refuses_bad_arguments(tmp_path, capsys, argv, message):
    assert play.main(play.parse_args([*argv, "--out", str(tmp_path)])) == 2
    assert message in capsys.readouterr().err


def test_render_clip_refuses_bad_arguments(tmp_path, capsys):
    assert render_clip.main(render_clip.parse_args(["decoupled", "--out", str(tmp_path / "clip.mp4")])) == 2
    assert "GIF" in capsys.readouterr().err
    assert render_clip.main(render_clip.parse_args(["decoupled", "--terrain", "moon"])) == 2
