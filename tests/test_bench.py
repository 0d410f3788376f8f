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


def ray_logs(tmp: Path) -> str:
    """The tail of Ray's own logs, so a failed cluster start says why."""
    parts = []
    for f in sorted(tmp.glob("session_latest/logs/*.err")) + sorted(tmp.glob("session_latest/logs/*.log")):
        text = f.read_text(errors="replace").strip()
        if text:
            parts.append(f"--- {f.name}\n{text[-800:]}")
    return "\n".join(parts)[-4000:]


def test_bench_on_a_ray_cluster(tmp_path):
    """A driver joins a running cluster at its GCS address (how a job on a cluster node runs).

    `ray://` (Ray Client) goes through the same ray.init(address=...) call, but its proxy starts
    a per-client server process that may take minutes on a loaded 2-core machine, so CI tests the
    direct driver connection."""
    pytest.importorskip("ray", reason="the cluster extra (ray[client]) is not installed")
    ray = shutil.which("ray", path=str(Path(sys.executable).parent))
    gcs = free_port()
    import tempfile
    tmp = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # Ray's socket paths must stay short
    start = subprocess.run([ray, "start", "--head", f"--port={gcs}", "--num-cpus=2", "--include-dashboard=false",
                            f"--temp-dir={tmp}", "--disable-usage-stats"],
                           capture_output=True, text=True, timeout=180)
    try:
        assert start.returncode == 0, start.stderr[-2000:] + ray_logs(tmp)
        out = tmp_path / "bench"
        proc = subprocess.run([*ICOIL, "bench", "--cluster", f"127.0.0.1:{gcs}", "--methods", "co",
                               "--levels", "easy", "--episodes", "1", "--boxes", "ground-truth", "--no-sensitivity",
                               "--out", str(out)], capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:] + ray_logs(tmp)
        assert f"Ray at 127.0.0.1:{gcs}" in proc.stdout
        check_outputs(out, 1)
    finally:
        subprocess.run([ray, "stop", "--force"], capture_output=True, timeout=120)
        shutil.rmtree(tmp, ignore_errors=True)
