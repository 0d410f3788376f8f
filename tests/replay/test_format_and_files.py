"""The file side without a network: format, writer, two independent readers, truncated files,
recovery, gap counting and the resim building blocks."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as BagReader
from rosbags.rosbag2.metadata import parse_qos

from keyspace import msgs
from keyspace.keys import SENSOR_QOS, QosProfile
from keyspace.types import rihs01, serialize
from replay import diff_commands, frames, open_recording
from replay.errors import CorruptRecordingError, RecordingNotFoundError
from replay.format import TopicFilter, qos_from_yaml, qos_yaml
from replay.gaps import SequenceTracker
from replay.inspect import recover, report, summarize
from replay.writer import RecordingWriter, WriterConfig

from .traffic import CMD, NS, frame_messages, topic_mix

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning:mcap_ros2")

T0 = 1_700_000_000_000_000_000
DT = 50_000_000  # 20 Hz


def write_run(path, n_frames=20, config=WriterConfig(chunk_size_bytes=200_000, bag_dir=False)):
    """Write n_frames of the demo mix; returns [(topic, type, log, pub, seq, msg)]."""
    written = []
    with RecordingWriter(path, config) as w:
        chans = {t: w.channel(t, ty, q) for t, ty, q in topic_mix()}
        for i in range(n_frames):
            stamp = T0 + i * DT
            for j, (topic, msg) in enumerate(frame_messages(i, stamp).items()):
                log_ns = stamp + 1_000_000 + j * 1000
                w.add(chans[topic], serialize(msg), log_time_ns=log_ns, publish_time_ns=stamp,
                      sequence=i + 1)
                written.append((topic, chans[topic].typename, log_ns, stamp, i + 1, msg))
    return written


def test_qos_yaml_reads_back_with_rosbags():
    q = parse_qos(qos_yaml(SENSOR_QOS))[0]
    assert (q.reliability.name, q.durability.name, q.history.name, q.depth) == (
        "BEST_EFFORT", "VOLATILE", "KEEP_LAST", 5)
    assert q.deadline.sec == 9223372036 and q.liveliness.name == "AUTOMATIC"
    assert qos_from_yaml(qos_yaml(SENSOR_QOS)) == SENSOR_QOS
    assert qos_from_yaml(qos_yaml(QosProfile(depth=3))) == QosProfile(depth=3)
    assert qos_from_yaml("not: [valid") == QosProfile()


def test_topic_filter():
    f = TopicFilter.of(["/twin/odom", "/twin/camera/*/image_raw", "/car"])
    assert f("/twin/odom") and f("/twin/camera/front/image_raw") and f("/car/control/cmd")
    assert not f("/twin/odometry") and not f("/twin/camera/front/camera_info") and not f("/carla")
    assert TopicFilter.of(None)("/anything")
    assert TopicFilter.of(["/a,/b"])("/b/x")


def test_sequence_tracker_counts_gaps_per_publisher():
    t = SequenceTracker()
    a, b = b"a" * 16, b"b" * 16
    for seq in (5, 6, 9, 10):          # joined late at 5: not a drop; 7, 8 missing
        t.observe("/x", a, seq)
    for seq in (1, 2, 3):               # another publisher on the same topic, no gaps
        t.observe("/x", b, seq)
    t.observe("/x", a, 10)              # duplicate
    t.overflow("/x", 3)
    d = t.topics["/x"]
    assert (d.gaps, d.reordered, d.overflow, d.total, len(d.publishers)) == (2, 1, 3, 5, 2)


def test_file_reads_back_with_mcap_ros2_and_rosbags(tmp_path):
    path = tmp_path / "run.mcap"
    written = write_run(path)
    # mcap's own view: profile, encodings, metadata
    with open(path, "rb") as f:
        r = make_reader(f)
        assert r.get_header().profile == "ros2"
        s = r.get_summary()
        assert {sc.encoding for sc in s.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in s.channels.values()} == {"cdr"}
        for c in s.channels.values():
            assert c.metadata["topic_type_hash"] == rihs01(s.schemas[c.schema_id].name)
            assert parse_qos(c.metadata["offered_qos_profiles"])
        assert s.chunk_indexes and {ci.compression for ci in s.chunk_indexes} == {"zstd"}
        assert any(m.name == "rosbag2" for m in r.iter_metadata())
    # reader 1: mcap + mcap-ros2-support, decoding from the schemas in the file
    got = list(read_ros2_messages(str(path)))
    assert len(got) == len(written)
    by_key = {(w[0], w[2]): w for w in written}
    for m in got:
        w = by_key[(m.channel.topic, m.log_time_ns)]
        assert m.publish_time_ns == w[3] and m.sequence_count == w[4]
        if w[1] == CMD:
            assert m.ros_msg.throttle == pytest.approx(w[5].throttle)
            assert m.ros_msg.reverse == w[5].reverse
    img = next(m for m in got if m.channel.topic.endswith("front/image_raw"))
    first = next(w for w in written if w[0] == img.channel.topic)
    assert bytes(img.ros_msg.data) == first[5].data.tobytes()
    # reader 2: rosbags, on the single file, decoding from the file's definitions
    with AnyReader([path]) as ar:
        assert {c.topic for c in ar.connections} == {t for t, _, _ in topic_mix()}
        n = 0
        for conn, ts, raw in ar.messages():
            msg = ar.deserialize(raw, conn.msgtype)
            w = by_key[(conn.topic, ts)]
            if conn.msgtype == "sensor_msgs/msg/Image":
                assert np.array_equal(np.asarray(msg.data), w[5].data)
            if conn.msgtype == "nav_msgs/msg/Odometry":
                assert msg.pose.pose.position.x == w[5].pose.pose.position.x
            n += 1
        assert n == len(written)


def test_bag_dir_reads_with_rosbags_directory_reader(tmp_path):
    path = tmp_path / "bag" / "bag_0.mcap"
    written = write_run(path, 5, WriterConfig(bag_dir=True))
    assert (tmp_path / "bag" / "metadata.yaml").exists()
    with BagReader(tmp_path / "bag") as r:
        assert r.message_count == len(written)
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in r.connections}
        assert qos[f"{NS}/camera/front/image_raw"].reliability.name == "BEST_EFFORT"
        assert qos[f"{NS}/odom"].reliability.name == "RELIABLE"
        assert sum(1 for _ in r.messages()) == len(written)


def test_open_recording_api(tmp_path):
    path = tmp_path / "run.mcap"
    written = write_run(path)
    rec = open_recording(path)
    assert rec.complete
    assert {t: i.count for t, i in rec.topics().items()} == {t: 20 for t, _, _ in topic_mix()}
    odom = list(rec.messages(topics=[f"{NS}/odom"]))
    assert [m.sequence for m in odom] == list(range(1, 21))
    assert all(m.publish_time_ns == T0 + i * DT for i, m in enumerate(odom))
    window = list(rec.messages(start_ns=T0 + 5 * DT, end_ns=T0 + 10 * DT))
    assert len(window) == 5 * 8 and all(T0 + 5 * DT <= m.log_time_ns < T0 + 10 * DT for m in window)
    cmds = list(rec.decoded(topics=[f"{NS}/control/cmd"]))
    exp = [w[5] for w in written if w[0] == f"{NS}/control/cmd"]
    assert [c.msg.steer for c in cmds] == pytest.approx([e.steer for e in exp])
    with pytest.raises(RecordingNotFoundError):
        open_recording(tmp_path / "nope.mcap")
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all" * 10)
    with pytest.raises(CorruptRecordingError):
        open_recording(tmp_path / "junk.mcap")


def test_truncated_file_reads_to_last_complete_chunk_and_recovers(tmp_path):
    path = tmp_path / "run.mcap"
    written = write_run(path, 20, WriterConfig(chunk_size_bytes=150_000))
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    chunks = sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 4
    cut = chunks[3].chunk_start_offset + chunks[3].chunk_length // 2  # inside the 4th chunk
    cut_path = tmp_path / "cut.mcap"
    cut_path.write_bytes(path.read_bytes()[:cut])
    rec = open_recording(cut_path)
    assert not rec.complete
    r = rec.recovery()
    in_first_three = sum(1 for w in written if w[2] <= chunks[2].message_end_time)
    assert r.chunks == 3 and r.messages == in_first_three and r.error
    got = list(rec.messages())
    assert [(m.topic, m.log_time_ns, m.sequence) for m in got] == [
        (w[0], w[2], w[4]) for w in written[:in_first_three]]
    assert "UNFINISHED" in report(summarize(rec))
    fixed = tmp_path / "fixed.mcap"
    assert recover(rec, fixed) == in_first_three
    again = open_recording(fixed)
    assert again.complete and sum(i.count for i in again.topics().values()) == in_first_three
    assert [m.data for m in again.messages()] == [m.data for m in got]
    assert sum(1 for _ in read_ros2_messages(str(fixed))) == in_first_three


def test_summary_reports_sequence_and_time_gaps(tmp_path):
    path = tmp_path / "gaps.mcap"
    with RecordingWriter(path) as w:
        ch = w.channel("/x/odom", "nav_msgs/msg/Odometry")
        for seq, t in ((1, 0.0), (2, 0.05), (5, 0.1), (6, 1.5)):
            stamp = T0 + int(t * 1e9)
            w.add(ch, serialize(msgs.odometry(stamp, 0, 0, 0, 0, 0)), log_time_ns=stamp,
                  publish_time_ns=stamp, sequence=seq)
    s = summarize(open_recording(path), gap_threshold_s=0.5)
    t = s.topics["/x/odom"]
    assert t.count == 4 and t.sequence_gaps == 2 and len(t.time_gaps) == 1
    assert t.time_gaps[0][1] == pytest.approx(1.4) and s.duration_s == pytest.approx(1.5)


def test_frames_and_command_diff(tmp_path):
    path = tmp_path / "run.mcap"
    write_run(path, 10)
    rec = open_recording(path)
    fr = list(frames(rec, f"{NS}/odom"))
    assert [f.index for f in fr] == list(range(10))
    assert all(f.stamp_ns == T0 + f.index * DT for f in fr)
    # the odom of frame i comes after its images (written first), so they are in the frame
    assert all(f"{NS}/camera/rear/image_raw" in f.new for f in fr)
    recorded = [(m.log_time_ns, i, m.msg) for i, m in enumerate(rec.decoded(topics=[f"{NS}/control/cmd"]))]
    assert diff_commands(recorded, recorded, f"{NS}/control/cmd") is None
    changed = [(t, i, msgs.vehicle_control(msgs.stamp_ns(m.header), m.throttle,
                                           m.steer + (0.1 if i == 6 else 0.0), m.brake, m.reverse))
               for t, i, m in recorded]
    d = diff_commands(recorded, changed, f"{NS}/control/cmd")
    assert (d.frame, d.field, d.time_ns) == (6, "steer", recorded[6][0])
    assert d.actual == pytest.approx(d.expected + 0.1)
    assert "frame 6" in str(d)
    short = diff_commands(recorded, changed[:4], f"{NS}/control/cmd", ignore=("steer",))
    assert (short.frame, short.field) == (4, "<missing>")
    assert diff_commands(recorded, changed, f"{NS}/control/cmd", ignore=("steer",)) is None


def test_decoded_skips_undecodable(tmp_path):
    path = tmp_path / "bad.mcap"
    with RecordingWriter(path) as w:
        ch = w.channel("/x/odom", "nav_msgs/msg/Odometry")
        w.add(ch, b"\x00\x01\x00\x00garbage", log_time_ns=T0, publish_time_ns=T0, sequence=1)
        w.add(ch, serialize(msgs.odometry(T0, 1.0, 0, 0, 0, 0)), log_time_ns=T0 + 1,
              publish_time_ns=T0, sequence=2)
    rec = open_recording(path)
    got = list(rec.decoded())
    assert len(got) == 1 and rec.undecodable == 1 and got[0].msg.pose.pose.position.x == 1.0
