"""`icoil bench`: the evaluation campaign on local processes and as Ray tasks on a cluster."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import free_port

ICOIL = [sys.executable, "-m", "keyspace.cli_main"]


def check_outputs(out: Path, episodes: int) -> dict:
    res = json.loads((out / "results.json").read_text())
    cell = res["co"]["easy"]
    assert cell["episodes"] == episodes and cell["success_rate"] == 1.0 and cell["collisions"] == 0
    assert cell["parking_time_s"]["min"] > 0 and cell["co_hz"] > 0
    assert "| co |" in (out / "table.md").read_text()
    return res


def test_bench_local_processes(tmp_path):
    out = tmp_path / "bench"
    proc = subprocess.run([*ICOIL, "bench", "--methods", "co", "--levels", "easy", "--episodes", "2", "--chunk", "1",
                           "--workers", "2", "--boxes", "ground-truth", "--no-sensitivity", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-2000:]
    check_outputs(out, 2)


def test_bench_on_a_ray_cluster(tmp_path):
    pytest.importorskip("ray", reason="the cluster extra (ray[client]) is not installed")
    ray = shutil.which("ray", path=str(Path(sys.executable).parent))
    gcs, client = free_port(), free_port()
    import tempfile
    tmp = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # Ray's socket paths must stay short
    start = subprocess.run([ray, "start", "--head", f"--port={gcs}", f"--ray-client-server-port={client}",
                            "--num-cpus=2", "--include-dashboard=false", f"--temp-dir={tmp}", "--disable-usage-stats"],
                           capture_output=True, text=True, timeout=180,
                           # a loaded 2-core machine starts the per-client server slowly
                           env={**os.environ, "RAY_CLIENT_SERVER_CHECK_CHANNEL_TIMEOUT_S": "180"})
    assert start.returncode == 0, start.stderr[-2000:]
    try:
        out = tmp_path / "bench"
        proc = subprocess.run([*ICOIL, "bench", "--cluster", f"ray://127.0.0.1:{client}", "--methods", "co",
                               "--levels", "easy", "--episodes", "1", "--boxes", "ground-truth", "--no-sensitivity",
                               "--out", str(out)], capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
        assert f"Ray at ray://127.0.0.1:{client}" in proc.stdout
        check_outputs(out, 1)
    finally:
        subprocess.run([ray, "stop", "--force"], capture_output=True, timeout=120)
        shutil.rmtree(tmp, ignore_errors=True)
