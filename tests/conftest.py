"""Shared fixtures: a real Zenoh router in its own process on a free loopback port, and a
check that no test leaks an open Zenoh session."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import pytest

from keyspace.session import SessionConfig, live_sessions, router_answers


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def router_endpoint():
    """``tcp/127.0.0.1:<port>`` with `icoil router` running there (a separate process)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "keyspace.cli_main", "router", "--listen", endpoint],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 15
    while not router_answers(endpoint) and time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"router died: {proc.stderr.read().decode()}")
        time.sleep(0.05)
    assert router_answers(endpoint), "router did not come up"
    yield endpoint
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()


@pytest.fixture
def zenoh_config(router_endpoint) -> SessionConfig:
    return SessionConfig(connect=(router_endpoint,))


@pytest.fixture
def peer_env(router_endpoint) -> dict[str, str]:
    """Environment for child processes: connect to the test router, nothing else."""
    env = dict(os.environ)
    env["ZENOH_CONFIG_OVERRIDE"] = f'connect/endpoints=["{router_endpoint}"]'
    env.pop("ZENOH_SESSION_CONFIG_URI", None)
    return env


@pytest.fixture(autouse=True)
def no_leaked_sessions():
    """Fail any test that leaves a Zenoh session open (STYLE.md 6)."""
    before = set(live_sessions())
    yield
    leaked = set(live_sessions()) - before
    assert not leaked, f"test leaked zenoh sessions: {sorted(leaked)}"
