"""The key space across two separate processes on loopback, through a real router."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from keyspace import keys, msgs, types
from keyspace.graph import GraphView
from keyspace.node import Node

from .samples import contract_types, sample

PEER = Path(__file__).with_name("echo_peer.py")
TYPES = contract_types()


@pytest.fixture
def echo_peer(peer_env):
    proc = subprocess.Popen([sys.executable, str(PEER), *TYPES], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, env=peer_env,
                            cwd=Path(__file__).parents[2])
    assert proc.stdout.readline().strip() == "ready"
    yield proc
    if proc.poll() is None:
        proc.stdin.close()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def _latest_stats(sub, timeout_s=5.0) -> dict:
    got = sub.wait(timeout_s)
    assert got is not None, "no stats from the peer"
    return json.loads(got[0].data)


def test_every_type_published_and_decoded_equal(zenoh_config, echo_peer):
    with Node("tester", "/test", config=zenoh_config) as node:
        stats = node.create_subscription("/echo/stats", "std_msgs/msg/String")
        outs = [node.create_subscription(f"/echo_out/t{i}", t) for i, t in enumerate(TYPES)]
        pubs = [node.create_publisher(f"/echo_in/t{i}", t) for i, t in enumerate(TYPES)]
        originals = {i: sample(t, 5 + i) for i, t in enumerate(TYPES)}
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and any(o.received == 0 for o in outs):
            for i, pub in enumerate(pubs):
                if outs[i].received == 0:
                    pub.publish(originals[i], source_time_ns=1_000 + i)
            time.sleep(0.2)
        missing = [TYPES[i] for i, o in enumerate(outs) if o.received == 0]
        assert not missing, f"not echoed: {missing}"
        for i, out in enumerate(outs):
            echoed, info = out.latest()
            assert types.serialize(echoed) == types.serialize(originals[i]), TYPES[i]
            assert info.source_time_ns == 1_000 + i  # the peer forwarded our source time
        report = _latest_stats(stats)
        first = report["infos"]["0"]
        assert first["sequence"] >= 1 and first["source_time_ns"] == 1_000
        assert first["gid"] == pubs[0].gid.hex()
        assert first["key"] == keys.data_key(0, "/echo_in/t0", TYPES[0])


def test_malformed_payload_does_not_end_the_subscriber(zenoh_config, echo_peer):
    idx = TYPES.index("nav_msgs/msg/Odometry")
    with Node("tester", "/test", config=zenoh_config) as node:
        stats = node.create_subscription("/echo/stats", "std_msgs/msg/String")
        out = node.create_subscription(f"/echo_out/t{idx}", TYPES[idx])
        pub = node.create_publisher(f"/echo_in/t{idx}", TYPES[idx])
        raw = node.session.declare_publisher(pub.key)
        time.sleep(0.5)
        good = msgs.odometry(5, 1.0, 2.0, 0.5, 0.2, 0.0)
        deadline = time.monotonic() + 10
        malformed = 0
        while time.monotonic() < deadline and (malformed < 2 or out.received == 0):
            raw.put(b"\x00\x01\x00\x00garbage")  # a CDR header, then nonsense
            raw.put(b"not cdr at all")
            pub.publish(good)
            time.sleep(0.2)
            malformed = _latest_stats(stats)["subs"][idx]["malformed"]
        raw.undeclare()
        assert malformed >= 2
        assert out.received >= 1, "the peer stopped handling good samples after bad ones"
        assert msgs.odometry_state(out.latest()[0])[:2] == (1.0, 2.0)


def test_liveliness_tokens_follow_their_entities(zenoh_config, peer_env):
    with Node("observer", "/", config=zenoh_config) as obs:
        graph = GraphView(obs.session)
        proc = subprocess.Popen([sys.executable, str(PEER), "std_msgs/msg/String"], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, text=True, env=peer_env)
        try:
            assert proc.stdout.readline().strip() == "ready"
            assert graph.wait_for(lambda g: "/test/echo_peer" in g.nodes(), 10)
            assert graph.wait_for(lambda g: "/echo_in/t0" in g.topics(), 10)
            assert graph.topics()["/echo_in/t0"] == {"std_msgs/msg/String"}
            kinds = {e.kind for e in graph.entities() if e.node == "echo_peer"}
            assert kinds == {"NN", "MP", "MS"}
            proc.stdin.close()
            proc.wait(timeout=10)
            assert graph.wait_for(lambda g: "/test/echo_peer" not in g.nodes(), 10)
            assert "/echo_in/t0" not in graph.topics()
        finally:
            if proc.poll() is None:
                proc.kill()
        # and within one process: a publisher's token goes with it
        with Node("local", "/twin", config=zenoh_config) as node:
            pub = node.create_publisher("odom", "nav_msgs/msg/Odometry")
            assert graph.wait_for(lambda g: "/twin/odom" in g.topics(), 10)
            node.destroy(pub)
            assert graph.wait_for(lambda g: "/twin/odom" not in g.topics(), 10)
        graph.close()


def test_latest_only_subscription_keeps_the_newest(zenoh_config):
    with Node("a", "/t", config=zenoh_config) as a, Node("b", "/t", config=zenoh_config) as b:
        seen = []

        def slow(msg, info):
            seen.append(info.sequence)
            time.sleep(0.05)
        b.create_subscription("img", "std_msgs/msg/String", slow, latest_only=True)
        pub = a.create_publisher("img", "std_msgs/msg/String")
        time.sleep(0.5)
        for i in range(50):
            pub.publish(msgs.string(str(i)))
        time.sleep(0.6)
        assert seen and seen[-1] == 50, seen
        assert len(seen) < 50  # intermediate frames were dropped, not queued


def test_callback_error_is_counted_and_the_subscription_goes_on(zenoh_config):
    with Node("a", "/t", config=zenoh_config) as a:
        calls = []

        def flaky(msg, info):
            calls.append(msg.data)
            if msg.data == "bad":
                raise ValueError("boom")
        sub = a.create_subscription("x", "std_msgs/msg/String", flaky)
        pub = a.create_publisher("x", "std_msgs/msg/String")
        time.sleep(0.3)
        for text in ("ok1", "bad", "ok2"):
            pub.publish(msgs.string(text))
        deadline = time.monotonic() + 5
        while len(calls) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert calls == ["ok1", "bad", "ok2"] and sub.callback_errors == 1
