#!/usr/bin/env python3
"""Writes golden CDR bytes for dropj's protocol types with an independent serializer.

The bytes come from `rosbags` (pure-Python ROS 1/2 serialization, not derived from our code),
using the `.msg` texts of `protocol/ros/dropj_msgs/msg/` and rosbags' own definitions of the
standard types. `protocol/tests/golden.rs` builds the same values in Rust and compares bytes.

    pip install rosbags
    python3 protocol/tests/golden/make_golden.py   # rewrites protocol/tests/golden/*.hex

The values below must match `golden_values()` in golden.rs field for field.
"""
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

HERE = Path(__file__).resolve().parent
MSG_DIR = HERE.parent.parent / "ros" / "dropj_msgs" / "msg"

store = get_typestore(Stores.ROS2_HUMBLE)
types = {}
for path in sorted(MSG_DIR.glob("*.msg")):
    types.update(get_types_from_msg(path.read_text(), f"dropj_msgs/msg/{path.stem}"))
store.register(types)

T = lambda name: store.types[name]
Time = T("builtin_interfaces/msg/Time")
Header = T("std_msgs/msg/Header")
Image = T("sensor_msgs/msg/Image")
CarAction = T("dropj_msgs/msg/CarAction")
CarTelemetry = T("dropj_msgs/msg/CarTelemetry")
EpisodeEvent = T("dropj_msgs/msg/EpisodeEvent")
Ping = T("dropj_msgs/msg/Ping")
ServiceStatus = T("dropj_msgs/msg/ServiceStatus")

header = Header(stamp=Time(sec=12, nanosec=340000000), frame_id="env0")
values = {
    "Time": (Time(sec=-3, nanosec=999), "builtin_interfaces/msg/Time"),
    "Header": (header, "std_msgs/msg/Header"),
    "Image": (
        Image(header=header, height=2, width=3, encoding="rgb8", is_bigendian=0, step=9,
              data=np.arange(18, dtype=np.uint8)),
        "sensor_msgs/msg/Image",
    ),
    "CarAction": (CarAction(steer=-1.0, gas=1.0, brake=0.8), "dropj_msgs/msg/CarAction"),
    "CarTelemetry": (
        CarTelemetry(header=header, env_index=2, step=17, x=220.5, y=-52.25, heading_rad=-0.085,
                     speed_mps=31.5, action=CarAction(steer=0.5, gas=1.0, brake=0.0), reward=10.0,
                     off_road=True, tiles_visited=5, tiles_total=291),
        "dropj_msgs/msg/CarTelemetry",
    ),
    "EpisodeEvent": (
        EpisodeEvent(header=header, kind=1, env_index=0, env_id="CarRacing-dropj-v1", seed=7,
                     steps=1000, end_reason="time_limit", episode_return=812.0, grass_rate=0.125,
                     chuckhole_rate=0.0, car_rate=0.0, tiles_visited=250),
        "dropj_msgs/msg/EpisodeEvent",
    ),
    "Ping": (Ping(seq=9, sent_ns=123456789012, payload=np.array([1, 2, 3], dtype=np.uint8)),
             "dropj_msgs/msg/Ping"),
    "ServiceStatus": (
        ServiceStatus(header=header, service="simulator", instance="sim0", pid=4242,
                      protocol_version=1, uptime_secs=3.5, received=100, malformed=2,
                      version_mismatch=1),
        "dropj_msgs/msg/ServiceStatus",
    ),
}

for name, (value, typename) in values.items():
    data = store.serialize_cdr(value, typename)
    (HERE / f"{name}.hex").write_text(bytes(data).hex() + "\n")
    print(f"{name}: {len(data)} bytes")
