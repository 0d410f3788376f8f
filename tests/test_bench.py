"""`icoil bench`: the evaluation campaign on local processes and as Ray tasks on a cluster."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from .conftest import free_port

ICOIL = [sys.executable, "-m", "keyspace.cli_main"]


def check_outputs(out: Path, episodes: int) -> dict:
    res = json.loads((out / "results.json").read_text())
    cell = res["co"]["easy"]
    assert cell["episodes"] == episodes and cell["success_rate"] == 1.0 and cell["collisions"] == 0
    assert cell["parking_time_s"]["min"] > 0 and cell["co_hz"] > 0
    assert 0 < cell["latency_ms"]["p50"] <= cell["latency_ms"]["max"]  # the lockstep twin measured it
    assert "| co |" in (out / "table.md").read_text()
    eps = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert all(e["command_latency_ms"]["p50"] > 0 for e in eps)
    assert sorted(e["seed"] for e in eps) == sorted(range(1000, 1000 + episodes))
    assert all(e["method"] == "co" and e["outcome"] == "success" and e["collisions"] == [] for e in eps)
    return res


def test_bench_local_processes(tmp_path):
    out = tmp_path / "bench"
    proc = subprocess.run([*ICOIL, "bench", "--methods", "co", "--levels", "easy", "--episodes", "2", "--chunk", "1",
                           "--workers", "2", "--boxes", "ground-truth", "--no-sensitivity", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-2000:]
    check_outputs(out, 2)


def ray_logs(tmp: Path) -> str:
    """The tail of Ray's own logs, so a failed cluster start says why."""
    parts = []
    for f in sorted(tmp.glob("session_latest/logs/*.err")) + sorted(tmp.glob("session_latest/logs/*.log")):
        text = f.read_text(errors="replace").strip()
        if text:
            parts.append(f"--- {f.name}\n{text[-800:]}")
    return "\n".join(parts)[-4000:]


@pytest.fixture
def ray_head(monkeypatch):
    """A one-node Ray cluster started with `ray start --head`; yields (ray executable, GCS port, temp dir).

    With token authentication (Ray >= 2.61 requires it of every cluster; older versions ignore
    the variables): the cluster, the client server and the bench driver share the token through
    RAY_AUTH_TOKEN, as a user's shell would (docs/evaluation.md)."""
    pytest.importorskip("ray", reason="the cluster extra (ray[client]) is not installed")
    import secrets
    monkeypatch.setenv("RAY_AUTH_MODE", "token")
    monkeypatch.setenv("RAY_AUTH_TOKEN", secrets.token_hex(16))
    ray = shutil.which("ray", path=str(Path(sys.executable).parent))
    gcs, proxy = free_port(), free_port()
    import tempfile
    tmp = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # Ray's socket paths must stay short
    start = subprocess.run([ray, "start", "--head", f"--port={gcs}", f"--ray-client-server-port={proxy}",
                            "--num-cpus=2", "--include-dashboard=false", f"--temp-dir={tmp}", "--disable-usage-stats"],
                           capture_output=True, text=True, timeout=180)
    try:
        assert start.returncode == 0, start.stderr[-2000:] + ray_logs(tmp)
        yield ray, gcs, tmp
    finally:
        subprocess.run([ray, "stop", "--force"], capture_output=True, timeout=120)
        shutil.rmtree(tmp, ignore_errors=True)


def run_bench_on(address: str, out: Path, tmp: Path) -> None:
    proc = subprocess.run([*ICOIL, "bench", "--cluster", address, "--methods", "co",
                           "--levels", "easy", "--episodes", "1", "--boxes", "ground-truth", "--no-sensitivity",
                           "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:] + ray_logs(tmp)
    assert f"Ray at {address}" in proc.stdout
    check_outputs(out, 1)


def test_bench_as_a_driver_on_a_ray_cluster(tmp_path, ray_head):
    """A driver joins a running cluster at its GCS address (how a job on a cluster node runs)."""
    _, gcs, tmp = ray_head
    run_bench_on(f"127.0.0.1:{gcs}", tmp_path / "bench", tmp)


def test_bench_through_ray_client(tmp_path, ray_head):
    """`--cluster ray://HOST:PORT` through a Ray Client server.

    The server runs in Ray's single-process ("legacy") mode: the proxy that `ray start --head`
    starts spawns one server process per client, which took over 3 minutes and then failed in a
    CI run on a loaded 2-core machine. The client side, the protocol and the bench code are the same."""
    _, gcs, tmp = ray_head
    port = free_port()
    server = subprocess.Popen([sys.executable, "-m", "ray.util.client.server", "--mode", "legacy",
                               "--address", f"127.0.0.1:{gcs}", "--host", "127.0.0.1", "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and server.poll() is None:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.2)
        assert server.poll() is None, server.stderr.read()[-2000:]
        run_bench_on(f"ray://127.0.0.1:{port}", tmp_path / "bench", tmp)
    finally:
        server.terminate()
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()


def test_a_chunk_keeps_the_recording_of_a_failed_episode_only(tmp_path):
    """--record-failures: the episode that times out leaves a readable MCAP of its topics; the
    one that parks leaves none."""
    from mcap.reader import make_reader

    from icoil.evaluation.runner import ChunkTask, run_chunk

    rec = tmp_path / "failures"
    parks = run_chunk(ChunkTask(method="co", level="easy", seeds=(1000,), boxes="ground-truth",
                                domain_id=7, record_dir=str(rec)))
    assert parks.error is None and [r["outcome"] for r in parks.records] == ["success"]
    assert not rec.exists() or not list(rec.iterdir())
    short = run_chunk(ChunkTask(method="co", level="easy", seeds=(1001,), boxes="ground-truth",
                                domain_id=8, timeout_s=2.0, record_dir=str(rec)))
    assert short.error is None and [r["outcome"] for r in short.records] == ["timeout"]
    path = rec / "co_easy_1001.mcap"
    assert short.records[0]["recording"] == str(path)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {ch.topic: summary.statistics.channel_message_counts.get(cid, 0)
              for cid, ch in summary.channels.items()}
    assert topics.get("/twin/odom", 0) >= 30          # 2 s at 20 Hz, lockstep
    assert topics.get("/twin/control/cmd", 0) >= 30
    assert "/twin/parking/task" in topics


def test_calibrate_writes_the_best_candidate_to_the_config(tmp_path):
    """`icoil calibrate` end to end on one validation seed per candidate: the sweep has a row per
    (lambda, T), the config it writes loads as the HSA settings of the best one."""
    from icoil.evaluation.calibrate import best_candidate
    from icoil.icoil_policy import load_hsa_config

    cfg, out = tmp_path / "hsa.toml", tmp_path / "cal"
    proc = subprocess.run([*ICOIL, "calibrate", "--lambdas", "0.001", "1000", "--levels", "easy", "--episodes", "1",
                           "--workers", "2", "--config", str(cfg), "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-2000:]
    sweep = json.loads((out / "sweep.json").read_text())
    assert [(s["lambda_"], s["window_frames"], s["episodes"]) for s in sweep] == [(0.001, 20, 1), (1000.0, 20, 1)]
    # lambda 1000 leaves IL in charge almost always, lambda 0.001 hands CO the scene
    assert sweep[0]["il_share"] < sweep[1]["il_share"]
    hsa = load_hsa_config(cfg)
    best = best_candidate(sweep)
    assert hsa.lambda_ == best["lambda_"] and hsa.guard_frames == 20
    assert f"best: lambda {best['lambda_']}" in proc.stdout
    written = cfg.read_text()  # the command and every candidate's figures stand in the config's comment
    assert "# Made by: icoil calibrate --lambdas 0.001 1000 --levels easy" in written
    assert "#   lambda 0.001, T 20: success" in written and "#   lambda 1000, T 20: success" in written
    bad = subprocess.run([*ICOIL, "calibrate", "--seed", "998", "--episodes", "5", "--config", str(cfg)],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "below 1000" in bad.stderr


def test_calibration_prefers_success_then_no_collisions_then_the_il_share_then_the_time():
    from icoil.evaluation.calibrate import best_candidate

    def row(lam, ok, coll, time_s, share):
        return {"lambda_": lam, "window_frames": 20, "success_rate": ok, "collisions": coll,
                "parking_time_mean_s": time_s, "il_share": share}

    sweep = [row(0.001, 1.0, 0, 15.0, 0.02), row(0.01, 1.0, 0, 16.0, 0.35), row(0.05, 1.0, 1, 14.0, 0.6),
             row(0.2, 0.9, 0, 13.0, 0.8)]
    assert best_candidate(sweep)["lambda_"] == 0.01            # as safe as 0.001, IL drives far more
    assert best_candidate(sweep, "time")["lambda_"] == 0.001   # as safe, and faster
    sweep[1]["success_rate"] = 0.95                             # a miss outranks any share
    assert best_candidate(sweep)["lambda_"] == 0.001
    with pytest.raises(ValueError):
        best_candidate(sweep, "share")


def test_wilson_interval_matches_the_textbook_values():
    from icoil.evaluation.bench import wilson_interval

    lo, hi = wilson_interval(13, 50)   # 26 %: 15.9 % - 39.6 %
    assert lo == pytest.approx(0.1587, abs=1e-3) and hi == pytest.approx(0.3955, abs=1e-3)
    lo, hi = wilson_interval(40, 40)   # all parked: the interval still admits failures
    assert hi == 1.0 and lo == pytest.approx(0.9124, abs=1e-3)
    assert wilson_interval(0, 0) is None
