"""agent/ros/keys.py against rmw_zenoh's own strings: keys, type hashes, QoS text, tokens, attachments."""

from __future__ import annotations

import pytest
from rosbags.typesys import Stores, get_typestore

from agent.ros import keys

# rmw_zenoh's example of a data key: /chatter, std_msgs/msg/String, domain 0. rosbags computes the
# same hash from the definition, independently of rmw_zenoh.
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
CHATTER_KEY = "0/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
# Captured from rmw_zenoh_cpp 0.2.13's talker (demo_nodes_cpp, QoS keep last 7) on domain 87, as
# published with another project's interoperability tests: its /chatter publisher's token and the
# attachment of its third sample
TALKER_ZID = "78cf7f7f723020cd89f943acf3eb2710"
TALKER_TOKEN = f"@ros2_lv/87/{TALKER_ZID}/0/11/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
TALKER_ATTACHMENT = bytes.fromhex("0300000000000000dca5f02d39ace8181031b1bb10e2fda68e3b7018e216540748")


def test_the_golden_key_and_hash_pass_through_unchanged():
    for store in (Stores.ROS2_HUMBLE, Stores.ROS2_JAZZY, Stores.LATEST):
        assert get_typestore(store).hash_rihs01("std_msgs/msg/String") == STRING_HASH
    assert keys.data_key(0, "/chatter", "std_msgs/msg/String", STRING_HASH) == CHATTER_KEY
    assert keys.data_key(0, "/chatter", "std_msgs/String", STRING_HASH) == CHATTER_KEY
    # inner slashes stay: they are the key's chunks
    assert keys.data_key(3, "/robot_7/scan", "sensor_msgs/msg/LaserScan", keys.NO_TYPE_HASH) == (
        "3/robot_7/scan/sensor_msgs::msg::dds_::LaserScan_/TypeHashNotSupported"
    )


def test_tokens_are_rmw_zenohs():
    node = keys.Node(domain=87, zid=TALKER_ZID, nid=0, name="talker")
    assert (
        node.publisher_token(11, "/chatter", "std_msgs/msg/String", STRING_HASH, keys.Qos(depth=7))
        == TALKER_TOKEN
    )
    assert node.token() == f"@ros2_lv/87/{TALKER_ZID}/0/0/NN/%/%/talker"
    ns = keys.Node(domain=0, zid="ab", nid=2, name="gw", namespace="/swarm/a", enclave="")
    assert ns.token() == "@ros2_lv/0/ab/2/2/NN/%/%swarm%a/gw"
    assert keys.Qos().text() == "::,10:,:,:,,"
    assert keys.Qos(reliable=False).text() == "2::,10:,:,:,,"
    assert keys.Qos(transient_local=True, depth=1).text() == ":1:,1:,:,:,,"


def test_attachments_count_from_one_and_read_back_as_rmw_zenoh_writes_them():
    seq, stamp, gid = keys.parse_attachment(TALKER_ATTACHMENT)
    assert seq == 3 and stamp > 1_700_000_000 * 10**9 and len(gid) == 16
    made = keys.Attachments(gid)
    made.next(0), made.next(0)
    assert made.next(stamp) == TALKER_ATTACHMENT
    assert len(TALKER_ATTACHMENT) == keys.ATTACHMENT_SIZE == 33


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: keys.data_key(0, "chatter", "std_msgs/msg/String", STRING_HASH), "absolute"),
        (lambda: keys.dds_type("String"), "not a ROS 2 message type"),
        (lambda: keys.Attachments(b"short"), "16 bytes"),
        (lambda: keys.parse_attachment(TALKER_ATTACHMENT[:-1]), "33 bytes"),
        (lambda: keys.parse_attachment(TALKER_ATTACHMENT[:16] + b"\x08" + TALKER_ATTACHMENT[17:]), "length"),
    ],
)
def test_what_is_not_the_contract_is_refused(call, message):
    with pytest.raises(ValueError, match=message):
        call()
