"""Message types, RIHS01 hashes, keys, tokens and attachments in rmw_zenoh form."""

from __future__ import annotations

import numpy as np
import pytest

from keyspace import keys, msgs, topics, types
from keyspace.errors import (AttachmentError, InvalidNameError, KeyFormatError, MalformedPayloadError,
                             UnknownTypeError)

from .samples import contract_types, sample

# Reference values as ROS 2 Jazzy computes them (seen on rmw_zenoh machines' data keys).
JAZZY_RIHS01 = {
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "geometry_msgs/msg/Twist": "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "sensor_msgs/msg/Image": "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    "nav_msgs/msg/Odometry": "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
}


@pytest.mark.parametrize("typename", sorted(JAZZY_RIHS01))
def test_rihs01_matches_ros_jazzy(typename):
    assert types.rihs01(typename) == JAZZY_RIHS01[typename]


def test_shipped_packages_registered():
    shipped = set(types.shipped_types())
    for name in ("carla_msgs/msg/CarlaEgoVehicleControl", "can_msgs/msg/Frame",
                 "vision_msgs/msg/Detection2DArray", "ackermann_msgs/msg/AckermannDriveStamped",
                 "icoil_msgs/msg/ControllerStatus", "icoil_msgs/msg/VehicleStatus",
                 "icoil_msgs/msg/EpisodeStatus"):
        assert name in shipped
        assert types.rihs01(name).startswith("RIHS01_") and len(types.rihs01(name)) == 71


def test_carla_control_fields_as_the_carla_bridge_defines_them():
    fields = [f for f, _ in types.typestore().fielddefs["carla_msgs/msg/CarlaEgoVehicleControl"][1]]
    assert fields == ["header", "throttle", "steer", "brake", "hand_brake", "reverse", "gear",
                      "manual_gear_shift"]


@pytest.mark.parametrize("typename", contract_types())
def test_cdr_round_trip(typename):
    msg = sample(typename, 3)
    data = types.serialize(msg)
    assert data[:4] == b"\x00\x01\x00\x00"  # plain little-endian CDR, as rmw_zenoh sends
    assert types.serialize(types.deserialize(data, typename)) == data


def test_malformed_payload_is_a_clear_error():
    data = types.serialize(sample("nav_msgs/msg/Odometry"))
    with pytest.raises(MalformedPayloadError):
        types.deserialize(data[:20], "nav_msgs/msg/Odometry")
    with pytest.raises(MalformedPayloadError):
        types.deserialize(b"\xff\xff\x00", "std_msgs/msg/String")
    with pytest.raises(UnknownTypeError):
        types.deserialize(data, "nope_msgs/msg/Nope")


def test_data_key_in_rmw_zenoh_form():
    assert keys.data_key(0, "/chatter", "std_msgs/msg/String") == (
        "0/chatter/std_msgs::msg::dds_::String_/" + JAZZY_RIHS01["std_msgs/msg/String"])
    key = keys.data_key(3, "/twin/odom", "nav_msgs/msg/Odometry")
    assert key == "3/twin/odom/nav_msgs::msg::dds_::Odometry_/" + JAZZY_RIHS01["nav_msgs/msg/Odometry"]
    parsed = keys.parse_data_key(key)
    assert (parsed.domain_id, parsed.topic, parsed.typename) == (3, "/twin/odom", "nav_msgs/msg/Odometry")


def test_liveliness_tokens_in_rmw_zenoh_form():
    zid = "aac3178e146ba6f1fc6e6a4085e77f21"
    assert keys.node_token(0, zid, 0, "/", "listener") == f"@ros2_lv/0/{zid}/0/0/NN/%/%/listener"
    token = keys.entity_token(0, zid, 0, 10, keys.EntityKind.SUBSCRIPTION, "/", "listener",
                              "/chatter", "std_msgs/msg/String", keys.QosProfile(depth=10))
    assert token == (f"@ros2_lv/0/{zid}/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/"
                     f"{JAZZY_RIHS01['std_msgs/msg/String']}/::,10:,:,:,,")
    pub = keys.entity_token(0, zid, 1, 4, keys.EntityKind.PUBLISHER, "/twin", "twin", "/twin/camera/front/image_raw",
                            "sensor_msgs/msg/Image", keys.SENSOR_QOS)
    assert "/MP/%/%twin/twin/%twin%camera%front%image_raw/sensor_msgs::msg::dds_::Image_/" in pub
    assert pub.endswith("/2::,5:,:,:,,")
    e = keys.parse_token(pub)
    assert (e.namespace, e.node, e.topic, e.typename, e.qos) == (
        "/twin", "twin", "/twin/camera/front/image_raw", "sensor_msgs/msg/Image", keys.SENSOR_QOS)


def test_attachment_33_bytes_round_trip():
    gid = bytes(range(16))
    att = keys.Attachment(sequence=7, source_time_ns=1_700_000_000_123_456_789, gid=gid)
    raw = att.encode()
    assert len(raw) == 33 and raw[16] == 16 and raw[:8] == (7).to_bytes(8, "little")
    assert keys.Attachment.decode(raw) == att
    with pytest.raises(AttachmentError):
        keys.Attachment.decode(raw[:-1])
    with pytest.raises(AttachmentError):
        keys.Attachment.decode(None)


def test_attachment_matches_zenoh_ext_serializer():
    import zenoh.ext as ze
    expected = ze.z_serialize((ze.Int64(7), ze.Int64(42), bytes(range(16)))).to_bytes()
    assert keys.Attachment(7, 42, bytes(range(16))).encode() == expected


@pytest.mark.parametrize("bad", ["odom", "/twin//odom", "/9lives", "/a b", "/"])
def test_bad_topic_names_rejected(bad):
    with pytest.raises(InvalidNameError):
        keys.validate_topic(bad)


def test_bad_tokens_rejected():
    with pytest.raises(KeyFormatError):
        keys.parse_token("@ros2_lv/0/z/0/0/NN//%/node")
    with pytest.raises(KeyFormatError):
        keys.parse_data_key("twin/odom")


def test_topic_contract_names():
    assert topics.ODOM.resolve("/twin") == "/twin/odom"
    assert topics.CONTROL_CMD.resolve("/car") == "/car/control/cmd"
    assert topics.CAMERA_IMAGE.resolve("/twin", "front") == "/twin/camera/front/image_raw"
    assert topics.BEV_IMAGE.resolve("/twin") == "/twin/bev/image"
    assert topics.DETECTIONS.resolve("/car") == "/car/perception/detections"
    assert topics.ICOIL_STATUS.resolve("/twin") == "/twin/icoil/status"
    assert topics.CLOCK.resolve("/twin") == "/clock"
    for spec in topics.ALL:
        types.msg_class(spec.typename)  # every contract type is known


def test_docs_carry_the_contract_table():
    from pathlib import Path
    doc = (Path(__file__).parents[2] / "docs" / "keyspace.md").read_text()
    assert topics.markdown_table() in doc, "docs/keyspace.md is out of date: paste topics.markdown_table()"


def test_image_helpers_round_trip():
    rgb = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    msg = msgs.image(rgb, 123, "cam")
    back = msgs.image_array(types.deserialize(types.serialize(msg), "sensor_msgs/msg/Image"))
    assert np.array_equal(back, rgb) and msgs.stamp_ns(msg.header) == 123
    depth = np.linspace(0, 1, 12, dtype=np.float32).reshape(3, 4)
    assert np.array_equal(msgs.image_array(msgs.image(depth, 0, "c", "32FC1")), depth)
    truncated = msgs.image(rgb, 0, "cam")
    truncated.data = truncated.data[:10]
    with pytest.raises(ValueError):
        msgs.image_array(truncated)
