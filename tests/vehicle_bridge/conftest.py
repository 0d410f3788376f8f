"""Fixtures for vehicle_bridge tests: fail any test that leaks an open python-can bus."""

from __future__ import annotations

import gc
import itertools

import can
import pytest

_channels = itertools.count()


def _open_buses() -> list[can.BusABC]:
    return [o for o in gc.get_objects()
            if isinstance(o, can.BusABC) and not getattr(o, "_is_shutdown", True)]


@pytest.fixture(autouse=True)
def no_leaked_bus():
    """Fails the test if it leaves a python-can bus open (and closes it)."""
    before = {id(b) for b in _open_buses()}
    yield
    leaked = [b for b in _open_buses() if id(b) not in before]
    for bus in leaked:
        bus.shutdown()
    if leaked:
        pytest.fail(f"test leaked {len(leaked)} open CAN bus(es): {leaked}")


@pytest.fixture
def channel() -> str:
    """A virtual-bus channel name private to one test."""
    return f"vb-test-{next(_channels)}"
