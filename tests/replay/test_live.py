"""Recording, playing and inspecting over a real Zenoh router (the ``router_endpoint`` fixture)."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from mcap_ros2.reader import read_ros2_messages
from rosbags.highlevel import AnyReader

from keyspace import msgs
from keyspace.keys import Attachment, data_key
from keyspace.node import Node
from keyspace.types import serialize
from replay import open_recording
from replay.play import PlayConfig, Player
from replay.record import Recorder, RecorderConfig
from replay.writer import RecordingWriter, WriterConfig

from .traffic import NS, frame_messages, topic_mix

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")
ICOIL = [sys.executable, "-m", "keyspace.cli_main"]
T0 = 1_700_000_000_000_000_000
DT = 50_000_000


def wait_until(pred, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def test_record_demo_mix_and_read_back_with_two_readers(zenoh_config, tmp_path):
    path = tmp_path / "live.mcap"
    n_frames = 12
    published = {}  # (topic, seq) -> (source time, message)
    with Node("rec_test", config=zenoh_config) as rec_node, Node("pub_test", NS, config=zenoh_config) as node:
        pubs = {t: node.create_publisher(t, ty, q) for t, ty, q in topic_mix()}
        with Recorder(rec_node.session, path, domain_id=rec_node.domain_id) as rec:
            time.sleep(0.5)  # let the subscription reach the publishers
            # warm-up frame: the first sample of a best-effort image publisher is sometimes lost
            # in transport (docs/replay.md, Performance); it is not part of what is checked
            warm = frame_messages(99, T0 - DT)
            for topic, msg in warm.items():
                pubs[topic].publish(msg, source_time_ns=T0 - DT)
            time.sleep(0.3)
            n_warm = rec.message_count
            node.session.put(f"{rec_node.domain_id}/not/a/ros/key", b"x")  # counted, not recorded
            for i in range(n_frames):
                stamp = T0 + i * DT
                for topic, msg in frame_messages(i, stamp).items():
                    seq = pubs[topic].publish(msg, source_time_ns=stamp)
                    published[(topic, seq)] = (stamp, msg)
                time.sleep(0.01)
            assert wait_until(lambda: rec.message_count == n_warm + len(published)), rec.message_count
            assert wait_until(lambda: rec.ignored_keys >= 1)
            before = time.time_ns()
        stats = {s.topic: s for s in rec.stats()}
    assert sum(s.count for s in stats.values()) == n_warm + len(published)
    assert all(s.count in (n_frames, n_frames + 1) for s in stats.values())
    assert all(s.drops == 0 and s.overflow == 0 and s.publishers == 1 for s in stats.values())

    # reader 1: mcap + mcap-ros2-support
    seen = 0
    for m in read_ros2_messages(str(path)):
        if m.publish_time_ns == T0 - DT:
            continue
        stamp, msg = published[(m.channel.topic, m.sequence_count)]
        assert m.publish_time_ns == stamp                     # publish_time = source time
        assert stamp < T0 + 10**18 and m.log_time_ns <= before  # log_time = receive (wall) time
        assert m.log_time_ns > before - 60 * 10**9
        if m.schema.name == "sensor_msgs/msg/Image":
            assert bytes(m.ros_msg.data) == msg.data.tobytes() and m.ros_msg.width == 160
        elif m.schema.name == "carla_msgs/msg/CarlaEgoVehicleControl":
            assert (m.ros_msg.throttle, m.ros_msg.steer, m.ros_msg.reverse) == pytest.approx(
                (msg.throttle, msg.steer, msg.reverse))
        elif m.schema.name == "icoil_msgs/msg/ControllerStatus":
            assert m.ros_msg.detail == msg.detail and m.ros_msg.uncertainty == pytest.approx(msg.uncertainty)
        seen += 1
    assert seen == len(published)
    # reader 2: rosbags (its own CDR decoder, types from the file's ros2msg schemas)
    with AnyReader([path]) as ar:
        n = 0
        for conn, _, raw in ar.messages():
            got = ar.deserialize(raw, conn.msgtype)
            if msgs.stamp_ns(got.header) == T0 - DT:
                continue
            stamps = [k for k in published if k[0] == conn.topic]
            assert stamps
            if conn.msgtype == "nav_msgs/msg/Odometry":
                exp = [published[k][1] for k in sorted(stamps, key=lambda k: k[1])]
                assert any(got.pose.pose.position.x == e.pose.pose.position.x for e in exp)
            if conn.msgtype == "vision_msgs/msg/Detection2DArray":
                assert [d.id for d in got.detections] == ["4", "6"]
            n += 1
        assert n == len(published)
    # QoS of the publishers (from their liveliness tokens) is in the channel metadata
    topics = open_recording(path).topics()
    assert "best_effort" in topics[f"{NS}/camera/front/image_raw"].qos_yaml
    assert "reliable" in topics[f"{NS}/odom"].qos_yaml


def test_drops_counted_from_sequence_gaps_and_topic_filter(zenoh_config, tmp_path):
    path = tmp_path / "gaps.mcap"
    odom_key = data_key(0, "/g/odom", "nav_msgs/msg/Odometry")
    cmd_key = data_key(0, "/g/control/cmd", "carla_msgs/msg/CarlaEgoVehicleControl")
    gid_a, gid_b = b"A" * 16, b"B" * 16
    with Node("rec_gaps", config=zenoh_config) as rn, Node("raw_pub", config=zenoh_config) as pn:
        cfg = RecorderConfig(topics=("/g/odom",))
        with Recorder(rn.session, path, config=cfg) as rec:
            time.sleep(0.5)
            payload = serialize(msgs.odometry(T0, 1.0, 2.0, 0.0, 0.0, 0.0))
            for gid, seqs in ((gid_a, (1, 2, 5, 6, 10)), (gid_b, (3, 4, 6))):
                for s in seqs:
                    pn.session.put(odom_key, payload, attachment=Attachment(s, T0 + s, gid).encode())
            pn.session.put(cmd_key, serialize(msgs.vehicle_control(T0)),
                           attachment=Attachment(1, T0, gid_a).encode())
            pn.session.put(odom_key, payload)  # no attachment: recorded, counted
            assert wait_until(lambda: rec.message_count == 9 and rec.filtered_out == 1)
        (st,) = rec.stats()
    assert (st.topic, st.count, st.drops, st.publishers) == ("/g/odom", 9, 2 + 3 + 1, 2)
    assert rec.missing_attachment == 1
    got = list(open_recording(path).messages())
    assert [m.sequence for m in got[:8]] == [1, 2, 5, 6, 10, 3, 4, 6]
    assert [m.publish_time_ns for m in got[:5]] == [T0 + s for s in (1, 2, 5, 6, 10)]


def _read_stderr_line(proc, needle, timeout_s=20.0):
    lines: list[str] = []

    def reader():
        for raw in proc.stderr:
            lines.append(raw.decode(errors="replace"))
            if needle in lines[-1]:
                return

    t = threading.Thread(target=reader, daemon=True)
    t.start()
    t.join(timeout_s)
    return any(needle in x for x in lines), "".join(lines)


def test_sigkill_leaves_a_file_readable_up_to_the_last_chunk(zenoh_config, peer_env, tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([*ICOIL, "record", str(path), "--chunk-period", "0.2", "--topics", "/k"],
                            env=peer_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        ok, err = _read_stderr_line(proc, "recording domain")
        assert ok, err
        with Node("kill_pub", "/k", config=zenoh_config) as node:
            pub = node.create_publisher("odom", "nav_msgs/msg/Odometry")
            time.sleep(1.0)
            for i in range(40):  # batch 1: flushed as complete chunks within ~0.3 s
                pub.publish(msgs.odometry(T0 + i, float(i), 0, 0, 0, 0), source_time_ns=T0 + i)
                time.sleep(0.005)
            time.sleep(1.0)
            for i in range(40, 45):  # batch 2: still in the open chunk when killed
                pub.publish(msgs.odometry(T0 + i, float(i), 0, 0, 0, 0), source_time_ns=T0 + i)
            time.sleep(0.05)
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    rec = open_recording(path)
    assert not rec.complete
    got = [m.sequence for m in rec.messages()]
    assert got[:40] == list(range(1, 41)) and len(got) <= 45
    r = rec.recovery()
    assert r.messages == len(got) and r.chunks >= 1 and r.bytes_readable <= r.file_bytes
    out = subprocess.run([*ICOIL, "inspect", str(path), "--recover", str(tmp_path / "fixed.mcap")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "UNFINISHED" in out.stdout and f"recovered {len(got)} messages" in out.stdout
    fixed = open_recording(tmp_path / "fixed.mcap")
    assert fixed.complete and [m.sequence for m in fixed.messages()] == got
    assert sum(1 for _ in read_ros2_messages(str(tmp_path / "fixed.mcap"))) == len(got)


def test_record_cli_sigint_finalizes_and_reports(zenoh_config, peer_env, tmp_path):
    out_dir = tmp_path / "bag"
    proc = subprocess.Popen([*ICOIL, "record", str(out_dir), "--bag-dir", "--topics", "/c"],
                            env=peer_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        ok, err = _read_stderr_line(proc, "recording domain")
        assert ok, err
        with Node("int_pub", "/c", config=zenoh_config) as node:
            pub = node.create_publisher("control/cmd", "carla_msgs/msg/CarlaEgoVehicleControl")
            time.sleep(1.0)
            for i in range(10):
                pub.publish(msgs.vehicle_control(T0 + i, throttle=0.1 * i), source_time_ns=T0 + i)
            time.sleep(0.5)
            proc.send_signal(signal.SIGINT)
            stdout, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
    text = stdout.decode()
    assert "/c/control/cmd" in text and "drops: 0" in text
    from rosbags.rosbag2 import Reader

    with Reader(out_dir) as r:  # a rosbag2 folder with metadata.yaml
        assert r.message_count == 10 and [c.topic for c in r.connections] == ["/c/control/cmd"]
    assert open_recording(out_dir / "bag_0.mcap").complete


def _write_timed(path, n=21, dt_ns=DT):
    with RecordingWriter(path, WriterConfig()) as w:
        ch = w.channel("/p/odom", "nav_msgs/msg/Odometry")
        img = w.channel("/p/camera/front/image_raw", "sensor_msgs/msg/Image")
        payloads = []
        for i in range(n):
            data = serialize(msgs.odometry(T0 + i * dt_ns, i * 0.1, 0, 0, 0, 0))
            w.add(ch, data, log_time_ns=T0 + i * dt_ns, publish_time_ns=T0 + i * dt_ns + 7, sequence=i + 1)
            payloads.append(data)
        w.add(img, serialize(msgs.image(np.zeros((120, 160, 3), np.uint8), T0, "front_optical")),
              log_time_ns=T0 + 5, publish_time_ns=T0, sequence=1)
    return payloads


@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_play_keeps_timing_scaled_by_rate(zenoh_config, tmp_path, rate):
    path = tmp_path / "timed.mcap"
    payloads = _write_timed(path)
    got: list[tuple[float, bytes, int]] = []
    with Node("play_sub", config=zenoh_config) as sn, Node("play", config=zenoh_config) as pn:
        sn.session.declare_subscriber(
            data_key(0, "/p/odom", "nav_msgs/msg/Odometry"),
            lambda s: got.append((time.monotonic(), s.payload.to_bytes(),
                                  Attachment.decode(s.attachment.to_bytes()).source_time_ns)))
        player = Player(pn, open_recording(path), PlayConfig(rate=rate, topics=("/p/odom",)))
        time.sleep(0.5)
        res = player.run()
        assert wait_until(lambda: len(got) == len(payloads), 5)
    assert res.published == len(payloads)
    assert [g[1] for g in got] == payloads  # the recorded bytes, in order
    assert [g[2] for g in got] == [T0 + i * DT + 7 for i in range(len(payloads))]
    span = got[-1][0] - got[0][0]
    assert span == pytest.approx(1.0 / rate, abs=0.12)


def test_play_cli_fast_window_and_inspect_plot(zenoh_config, peer_env, tmp_path):
    path = tmp_path / "run.mcap"
    with RecordingWriter(path) as w:
        chans = {t: w.channel(t, ty, q) for t, ty, q in topic_mix()}
        for i in range(30):
            stamp = T0 + i * DT
            for j, (topic, msg) in enumerate(frame_messages(i, stamp).items()):
                w.add(chans[topic], serialize(msg), log_time_ns=stamp + j, publish_time_ns=stamp,
                      sequence=i + 1)
    got = []
    with Node("cli_sub", config=zenoh_config) as sn:
        sn.session.declare_subscriber(data_key(0, f"{NS}/control/cmd", "carla_msgs/msg/CarlaEgoVehicleControl"),
                                      lambda s: got.append(s.payload.to_bytes()))
        out = subprocess.run([*ICOIL, "play", str(path), "--fast", "--start", "0.5", "--end", "1.0",
                              "--topics", f"{NS}/control", "--wait", "1.0"],
                             env=peer_env, capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        assert wait_until(lambda: len(got) == 10, 5), len(got)
    assert "published 10 messages" in out.stderr
    rec = open_recording(path)
    exp = [m.data for m in rec.messages(topics=[f"{NS}/control/cmd"], start_ns=T0 + 10 * DT,
                                        end_ns=T0 + 20 * DT)]
    assert got == exp
    png = tmp_path / "run.png"
    out = subprocess.run([*ICOIL, "inspect", str(path), "--plot", str(png)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "odom 30, cmd 30, status 30" in out.stdout and f"{NS}/camera/front/image_raw" in out.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
