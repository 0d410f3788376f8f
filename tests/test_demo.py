"""The README's main job: `icoil demo` on a machine with nothing else running."""

from __future__ import annotations

import json
import subprocess
import sys

from replay import open_recording

from .conftest import free_port


def test_icoil_demo_parks_and_writes_its_outputs(tmp_path):
    """The default: normal level, iCOIL with the shipped model, boxes and BEV from perception;
    its recording re-simulates with zero divergence."""
    out = tmp_path / "out"
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # no router there: the demo starts its own
    proc = subprocess.run([sys.executable, "-m", "keyspace.cli_main", "demo", "--out", str(out),
                           "--connect", endpoint], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    assert "started the embedded Zenoh router" in proc.stdout
    assert "outcome: success" in proc.stdout
    for name in ("demo.mcap", "trajectory.png", "modes.png", "summary.json", "episode.json"):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "success" and summary["parking_time_s"] > 0
    assert set(summary["mode_share"]) == {"il", "co"} and summary["co_hz"] > 0
    assert summary["recording"]["drops"] == 0
    topics = open_recording(out / "demo.mcap").topics()
    for t in ("/twin/odom", "/twin/control/cmd", "/twin/camera/front/image_raw", "/twin/icoil/status",
              "/twin/ground_truth/detections", "/twin/perception/detections", "/twin/bev/image"):
        assert t in topics and topics[t].count > 0, t
    assert summary["mode"] == "icoil" and summary["boxes"] == "perception" and summary["il_hz"] > 0
    from replay.cli import resim_main

    assert resim_main([str(out / "demo.mcap"), "--mode", "icoil", "--boxes", "perception", "--no-progress",
                       "--out", str(tmp_path / "diff.json"), "--tol", "0"]) == 0
    diff = json.loads((tmp_path / "diff.json").read_text())
    assert diff["frames"] > 100 and diff["first_divergence"] is None and diff["divergent_frames"] == 0


def test_an_il_demo_recording_re_simulates_with_zero_divergence(tmp_path):
    """IL alone with the shipped model (BEV + state: the goal from the task, the speed from the
    odometry, the gear of the command sent): `icoil resim` re-makes every command bit for bit
    from the recording, so the state's inputs are all on the wire. Whatever the outcome."""
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "keyspace.cli_main", "demo", "--out", str(out), "--mode", "il",
                           "--level", "easy", "--seed", "2009", "--connect", f"tcp/127.0.0.1:{free_port()}"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode in (0, 1) and "outcome:" in proc.stdout, proc.stdout + proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "il" and summary["mode_share"]["il"] > 0.9
    from replay.cli import resim_main

    assert resim_main([str(out / "demo.mcap"), "--mode", "il", "--boxes", "perception", "--no-progress",
                       "--out", str(tmp_path / "diff.json"), "--tol", "0"]) == 0
    diff = json.loads((tmp_path / "diff.json").read_text())
    assert diff["frames"] > 50 and diff["first_divergence"] is None and diff["divergent_frames"] == 0
