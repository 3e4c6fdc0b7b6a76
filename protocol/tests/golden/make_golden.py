#!/usr/bin/env python3
"""Writes golden CDR bytes for every dropj protocol type with an independent serializer.

For each type, `values.json` holds one value (field names as in the `.msg` texts). This script
builds the value with Python `rosbags` (pure-Python ROS 2 serialization, not derived from our
code) from the `.msg` texts of `protocol/ros/dropj_msgs/msg/` and rosbags' own definitions of
the standard types, serializes it, and writes `<Type>.hex`. `protocol/tests/golden.rs`
deserializes the same JSON into the Rust type, encodes it and compares the bytes.

    pip install rosbags numpy
    python3 protocol/tests/golden/make_golden.py     # (make golden)

A new message type needs an entry in VALUES below; the Rust test fails until it has one.
"""
import json
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Nodetype

HERE = Path(__file__).resolve().parent
MSG_DIR = HERE.parent.parent / "ros" / "dropj_msgs" / "msg"

header = {"stamp": {"sec": 12, "nanosec": 340000000}, "frame_id": "env0"}
image = {"header": header, "height": 2, "width": 3, "encoding": "rgb8", "is_bigendian": 0,
         "step": 9, "data": list(range(18))}
action = {"steer": -1.0, "gas": 1.0, "brake": 0.8}
telemetry = {"header": header, "env_index": 2, "step": 17, "x": 220.5, "y": -52.25,
             "heading_rad": -0.085, "speed_mps": 31.5,
             "action": {"steer": 0.5, "gas": 1.0, "brake": 0.0}, "reward": 10.0,
             "off_road": True, "tiles_visited": 5, "tiles_total": 291}
episode = {"header": header, "kind": 1, "env_index": 0, "env_id": "CarRacing-dropj-v1",
           "seed": 7, "steps": 1000, "end_reason": "time_limit", "episode_return": 812.0,
           "grass_rate": 0.125, "chuckhole_rate": 0.0, "car_rate": 0.0, "tiles_visited": 250}

segment_a = {"file": "dream-0007.mcap", "episode": 0, "start": 130, "length": 2}
segment_b = {"file": "dream-0002.mcap", "episode": 1, "start": 979, "length": 2}
label = {"header": header, "label_id": 42, "query_id": "q000123", "protocol": "dropj",
         "labeller": "synth-0", "mu": 0.75, "kind": 0, "segment_a": segment_a,
         "segment_b": segment_b, "wm_hash": "ab12", "k": 2, "dim": 3,
         "rows_a": [0.5, -1.25, 3.0, 0.0, 1.0, -1.0], "rows_b": [0.25, 0.5, -0.5, 2.0, -1.0, 0.6],
         "reward": 0.0}
sparse_label = {"header": header, "label_id": 43, "query_id": "q000124-t07", "protocol": "sparse",
                "labeller": "synth-0", "mu": 0.0, "kind": 1,
                "segment_a": {"file": "dream-0003.mcap", "episode": 0, "start": 206, "length": 1},
                "segment_b": {"file": "", "episode": 0, "start": 0, "length": 0},
                "wm_hash": "ab12", "k": 1, "dim": 3, "rows_a": [0.5, 0.0, 0.8], "rows_b": [],
                "reward": -1.0}

VALUES = {
    "builtin_interfaces/msg/Time": {"sec": -3, "nanosec": 999},
    "std_msgs/msg/Header": header,
    "sensor_msgs/msg/Image": image,
    "dropj_msgs/msg/CarAction": action,
    "dropj_msgs/msg/CarTelemetry": telemetry,
    "dropj_msgs/msg/EpisodeEvent": episode,
    "dropj_msgs/msg/SimReset": {"env_index": 1, "has_seed": True, "seed": 42},
    "dropj_msgs/msg/SimResetReply": {"env_index": 1, "seed": 42, "env_id": "CarRacing-dropj-v1",
                                     "obs": image, "telemetry": telemetry},
    "dropj_msgs/msg/SimStep": {"env_index": 3, "action": action},
    "dropj_msgs/msg/SimStepReply": {"env_index": 3, "reward": -1.0, "terminated": False,
                                    "truncated": True, "end_reason": "time_limit", "succ": False,
                                    "crash": True, "chuck": False, "car": True, "obs": image,
                                    "telemetry": telemetry, "episode": episode},
    "dropj_msgs/msg/Ping": {"seq": 9, "sent_ns": 123456789012, "payload": [1, 2, 3]},
    "dropj_msgs/msg/ServiceStatus": {"header": header, "service": "simulator", "instance": "sim0",
                                     "pid": 4242, "protocol_version": 1, "uptime_secs": 3.5,
                                     "received": 100, "malformed": 2, "version_mismatch": 1},
    "dropj_msgs/msg/RecorderCommand": {"command": 3, "label": "split-here"},
    "dropj_msgs/msg/RecorderState": {"header": header, "recording": True,
                                     "file": "runs/rec/cr_0001.mcap", "files_finished": 1,
                                     "file_messages": 1234, "total_messages": 5678,
                                     "file_bytes": 9876543, "drops": 2, "skipped": 1,
                                     "message": "ok"},
    "dropj_msgs/msg/WmEncode": {"count": 2, "size_px": 1, "rgb": [1, 2, 3, 250, 251, 252]},
    "dropj_msgs/msg/WmEncodeReply": {"model_hash": "ab12", "count": 2, "z_dim": 2,
                                     "mu": [0.5, -1.25, 3.0, 0.0],
                                     "log_var": [-2.0, -0.5, 0.25, -8.0]},
    "dropj_msgs/msg/WmDecode": {"count": 1, "z": [0.5, -1.25, 3.0]},
    "dropj_msgs/msg/WmDecodeReply": {"model_hash": "ab12", "count": 1, "size_px": 1,
                                     "rgb": [9, 8, 7]},
    "dropj_msgs/msg/WmDreamReset": {"session": "play-1", "size_px": 0, "frame": [],
                                    "z": [0.25, -0.5], "mode": 1, "temperature": 1.0,
                                    "seed": 77},
    "dropj_msgs/msg/WmDreamStep": {"session": "play-1", "action": action},
    "dropj_msgs/msg/WmDreamState": {"model_hash": "ab12", "session": "play-1", "step": 3,
                                    "z": [0.25, -0.5], "c": [0.125], "h": [-0.75],
                                    "size_px": 1, "frame": [1, 2, 3]},
    "dropj_msgs/msg/WmModelVersion": {"header": header, "content_hash": "ab12",
                                      "checkpoint": "runs/wm-quick", "preset": "quick",
                                      "arch_json": "{}", "train_json": "{\"seed\":0}",
                                      "metrics_json": "{}", "answered": 10, "refused": 2},
    "dropj_msgs/msg/LabelSegment": segment_a,
    "dropj_msgs/msg/FeedbackLabel": label,
    "dropj_msgs/msg/LabelsRequest": {"after_label_id": 41, "max_labels": 64},
    "dropj_msgs/msg/LabelBatch": {"header": header, "labels": [label, sparse_label],
                                  "last_label_id": 43, "more": True, "total": 100},
    "dropj_msgs/msg/RewardModelVersion": {"header": header, "content_hash": "cd34",
                                          "checkpoint": "runs/reward/serve/v0003", "kind": "pref",
                                          "wm_hash": "ab12", "dim": 547, "label_count": 300,
                                          "last_label_id": 312, "labels_refused": 2,
                                          "heldout_argmax_accuracy": 0.875,
                                          "heldout_equal_accuracy": -1.0,
                                          "metrics_json": "{\"train_secs\":4.5}",
                                          "train_json": "{\"epochs\":60}"},
    "dropj_msgs/msg/LabelRecheck": {"header": header, "label_id": 42, "query_id": "q000123",
                                    "labeller": "synth-0", "mu": 1.0, "mu_hat_mean": 0.125,
                                    "mu_hat_std": 0.0625, "tau_mean": 0.1, "tau_std": 0.05,
                                    "reward_hash": "cd34"},
}

store = get_typestore(Stores.ROS2_HUMBLE)
types = {}
for path in sorted(MSG_DIR.glob("*.msg")):
    types.update(get_types_from_msg(path.read_text(), f"dropj_msgs/msg/{path.stem}"))
store.register(types)

NP = {"uint8": np.uint8, "int8": np.int8, "uint16": np.uint16, "int16": np.int16,
      "uint32": np.uint32, "int32": np.int32, "uint64": np.uint64, "int64": np.int64,
      "float32": np.float32, "float64": np.float64}


def build(typename, value):
    """A rosbags message of `typename` from a JSON-like dict."""
    _, fields = store.fielddefs[typename]
    kwargs = {}
    for name, (node, desc) in fields:
        v = value[name]
        if node == Nodetype.NAME:
            kwargs[name] = build(desc, v)
        elif node in (Nodetype.SEQUENCE, Nodetype.ARRAY):
            (inner_node, inner_desc), _ = desc
            if inner_node == Nodetype.BASE and inner_desc[0] in NP:
                kwargs[name] = np.array(v, dtype=NP[inner_desc[0]])
            elif inner_node == Nodetype.NAME:
                kwargs[name] = [build(inner_desc, x) for x in v]
            else:
                kwargs[name] = list(v)
        else:
            kwargs[name] = v
    return store.types[typename](**kwargs)


(HERE / "values.json").write_text(json.dumps(VALUES, indent=1) + "\n")
for typename, value in VALUES.items():
    data = store.serialize_cdr(build(typename, value), typename)
    short = typename.rsplit("/", 1)[-1]
    (HERE / f"{short}.hex").write_text(bytes(data).hex() + "\n")
    print(f"{typename}: {len(data)} bytes")
