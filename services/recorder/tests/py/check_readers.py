"""Reads a dropj recording with Python `rosbags` (AnyReader on the bare .mcap) and with the
Python `mcap` reader (messages decoded from the file's own ros2msg schemas), and checks every
message field by field against what `services/recorder/tests/e2e.rs` published.

Usage: check_readers.py FILE.mcap N   (N = steps published)
Exit 0 when every check passes; prints what it checked.
"""

import sys
from pathlib import Path

from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

BASE = "/dropj/py/simulator/sim0"


def expect_obs(k, m):
    assert m.header.frame_id == "env0", m.header.frame_id
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (0, k * 20_000_000), m.header.stamp
    assert (m.height, m.width, m.encoding, m.is_bigendian, m.step) == (6, 8, "rgb8", 0, 24)
    data = bytes(m.data)
    assert data == bytes((k + i) % 256 for i in range(6 * 8 * 3)), f"obs {k} pixels differ"


def expect_telemetry(k, m):
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (0, k * 20_000_000)
    assert (m.env_index, m.step, m.tiles_visited, m.tiles_total) == (0, k, k, 300)
    assert abs(m.x - k * 1.5) < 1e-6 and abs(m.speed_mps - 3.25) < 1e-6
    assert abs(m.action.steer - (-1.0 if k % 2 else 1.0)) < 1e-6 and abs(m.action.brake - 0.8) < 1e-6
    assert abs(m.reward - (10.0 if k % 3 == 0 else -1.0)) < 1e-6
    assert bool(m.off_road) == (k % 4 == 1)


def expect_episode(k, m, n):
    assert m.kind == k and m.env_id == "CarRacing-dropj-v1" and m.seed == 42
    if k == 1:
        assert m.steps == n and m.end_reason == "time_limit" and abs(m.episode_return - 12.5) < 1e-6


def check(topic, k, m, n):
    if topic == BASE + "/obs":
        expect_obs(k, m)
    elif topic == BASE + "/telemetry":
        expect_telemetry(k, m)
    elif topic == BASE + "/episode":
        expect_episode(k, m, n)
    else:
        raise AssertionError(f"unexpected topic {topic}")


def expected_counts(n):
    return {BASE + "/obs": n, BASE + "/telemetry": n, BASE + "/episode": 2}


def with_rosbags(path, n):
    counts = {}
    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types[BASE + "/obs"] == "sensor_msgs/msg/Image", types
        assert types[BASE + "/telemetry"] == "dropj_msgs/msg/CarTelemetry", types
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            k = counts.get(conn.topic, 0)
            check(conn.topic, k, msg, n)
            counts[conn.topic] = k + 1
    assert counts == expected_counts(n), counts
    print(f"rosbags AnyReader: {sum(counts.values())} messages ok")


def with_mcap(path, n):
    store = get_typestore(Stores.EMPTY)
    counts = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 2 * n + 2
        assert reader.get_header().profile == "ros2"
        registered = set()
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            if schema.name not in registered:
                store.register(parse_schema(schema.name, schema.data.decode()))
                registered.add(schema.name)
            msg = store.deserialize_cdr(message.data, schema.name)
            k = counts.get(channel.topic, 0)
            check(channel.topic, k, msg, n)
            counts[channel.topic] = k + 1
    assert counts == expected_counts(n), counts
    print(f"python mcap reader: {sum(counts.values())} messages ok")


def parse_schema(name, text):
    """Splits a ros2msg schema (definition + `MSG: pkg/Type` dependencies) into types."""
    types = {}
    parts = text.split("=" * 80 + "\n")
    types.update(get_types_from_msg(parts[0], name))
    for dep in parts[1:]:
        first, _, body = dep.partition("\n")
        assert first.startswith("MSG: "), first
        dep_name = first[5:].strip()
        if "/msg/" not in dep_name:
            dep_name = dep_name.replace("/", "/msg/", 1)
        types.update(get_types_from_msg(body, dep_name))
    return types


def main():
    path = Path(sys.argv[1])
    n = int(sys.argv[2])
    with_rosbags(path, n)
    with_mcap(path, n)


if __name__ == "__main__":
    main()
