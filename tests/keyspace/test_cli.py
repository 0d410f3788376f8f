"""The `icoil` command: subcommands listed; router and topics commands work."""

from __future__ import annotations

import subprocess
import sys
import time

from keyspace.session import router_answers

from ..conftest import free_port


def icoil(*args, **kw):
    return subprocess.run([sys.executable, "-m", "keyspace.cli_main", *args], capture_output=True,
                          text=True, timeout=kw.pop("timeout", 60), **kw)


def test_help_lists_subcommands():
    out = icoil("--help")
    assert out.returncode == 0
    for name in ("router", "demo", "topics"):
        assert f"\n  {name}" in out.stdout
    assert "unavailable" not in out.stdout, out.stdout


def test_unknown_command_is_an_error():
    out = icoil("frobnicate")
    assert out.returncode == 2 and "unknown command" in out.stderr


def test_router_serves_and_exits(peer_env):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "keyspace.cli_main", "router", "--listen", endpoint,
                             "--duration", "20"], stdout=subprocess.PIPE, text=True)
    try:
        assert "listening on" in proc.stdout.readline()
        assert router_answers(endpoint)
        topics = icoil("topics", "--connect", endpoint, "--wait", "0.5")
        assert topics.returncode == 0 and "topics:" in topics.stdout
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0
    deadline = time.monotonic() + 5
    while router_answers(endpoint) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not router_answers(endpoint)
