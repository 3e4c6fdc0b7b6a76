"""A stand-in "ROS 2 robot" on an independent DDS implementation (Eclipse Cyclone DDS, the
`cyclonedds` package), for the bridge's done-when test (services/ros2-bridge/tests/cyclonedds.rs).

It declares the ROS 2 types as ROS 2 puts them on the wire (`sensor_msgs::msg::dds_::Image_`,
`dropj_msgs::msg::dds_::CarTelemetry_`, `dropj_msgs::msg::dds_::CarAction_`, plain CDR), reads
the simulator's frames and telemetry through the bridge, then writes full-gas CarActions and
watches the car's speed rise. It prints one JSON line with what it saw and exits 0 when all of
it happened, 1 otherwise. ROS 2 topics are `rt/<name>` on DDS.

    python3 ros2_robot.py --domain 17 --image /dropj/sim0/image \
        --telemetry /dropj/sim0/telemetry --action /dropj/sim0/action
"""

import argparse
import json
import sys
import time
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float32, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


@dataclass
class CarAction(IdlStruct, typename="dropj_msgs::msg::dds_::CarAction_"):
    steer: float32
    gas: float32
    brake: float32


@dataclass
class ShortAction(IdlStruct, typename="dropj_msgs::msg::dds_::CarAction_"):
    """The right type name with a body too short to be a CarAction: must not deserialize."""
    steer: uint8


@dataclass
class Wrong(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    """Another type on the action topic: a wrong-typed publisher."""
    data: str


@dataclass
class CarTelemetry(IdlStruct, typename="dropj_msgs::msg::dds_::CarTelemetry_"):
    header: Header
    env_index: uint32
    step: uint32
    x: float32
    y: float32
    heading_rad: float32
    speed_mps: float32
    action: CarAction
    reward: float32
    off_road: bool
    tiles_visited: uint32
    tiles_total: uint32


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--image", required=True, help="ROS 2 topic of the frames")
    ap.add_argument("--telemetry", required=True, help="ROS 2 topic of the telemetry")
    ap.add_argument("--action", required=True, help="ROS 2 topic of the commands")
    ap.add_argument("--frames", type=int, default=20, help="frames to receive first")
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--bad", action="store_true",
                    help="first send bad input on the action topic: a NaN command, a body that "
                         "does not deserialize, a publisher of another type")
    args = ap.parse_args()

    cdr = Policy.DataRepresentation(use_cdrv0_representation=True)
    best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(8), cdr)
    reliable = Qos(
        Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepAll, cdr
    )
    dp = DomainParticipant(args.domain)
    images = DataReader(dp, Topic(dp, "rt" + args.image, Image), qos=best_effort)
    telemetry = DataReader(dp, Topic(dp, "rt" + args.telemetry, CarTelemetry), qos=best_effort)
    actions = DataWriter(dp, Topic(dp, "rt" + args.action, CarAction), qos=reliable)

    out = {"frames": 0, "sizes": [], "encodings": [], "stamps_rise": True, "speeds_before": [],
           "speeds_after": [], "bad_frames": 0}
    deadline = time.monotonic() + args.timeout
    last_stamp = None
    while out["frames"] < args.frames and time.monotonic() < deadline:
        for img in images.take(N=16):
            if not isinstance(img, Image):
                continue
            out["frames"] += 1
            size = f"{img.width}x{img.height}"
            if size not in out["sizes"]:
                out["sizes"].append(size)
            if img.encoding not in out["encodings"]:
                out["encodings"].append(img.encoding)
            if len(img.data) != img.height * img.step or img.step != 3 * img.width:
                out["bad_frames"] += 1
            stamp = img.header.stamp.sec * 10**9 + img.header.stamp.nanosec
            if last_stamp is not None and stamp < last_stamp:
                out["stamps_rise"] = False
            last_stamp = stamp
        for t in telemetry.take(N=16):
            if isinstance(t, CarTelemetry):
                out["speeds_before"].append(round(float(t.speed_mps), 3))
        time.sleep(0.01)

    if args.bad:
        # Each bad writer in a participant of its own (one type per topic per participant).
        keep = []
        nan_w = DataWriter(dp, Topic(dp, "rt" + args.action, CarAction), qos=reliable)
        dp2 = DomainParticipant(args.domain)
        short_w = DataWriter(dp2, Topic(dp2, "rt" + args.action, ShortAction), qos=reliable)
        dp3 = DomainParticipant(args.domain)
        wrong_w = DataWriter(dp3, Topic(dp3, "rt" + args.action, Wrong), qos=reliable)
        keep += [nan_w, short_w, wrong_w, dp2, dp3]
        time.sleep(1.0)
        for _ in range(3):
            nan_w.write(CarAction(steer=0.0, gas=float("nan"), brake=0.0))
            short_w.write(ShortAction(steer=7))
            wrong_w.write(Wrong(data="not an action"))
            time.sleep(0.1)
        time.sleep(1.5)
        out["bad_sent"] = 9

    # Full gas for a few seconds: the simulated car must speed up.
    drive_until = min(deadline, time.monotonic() + 4.0)
    while time.monotonic() < drive_until:
        actions.write(CarAction(steer=0.0, gas=1.0, brake=0.0))
        for t in telemetry.take(N=16):
            if isinstance(t, CarTelemetry):
                out["speeds_after"].append(round(float(t.speed_mps), 3))
        time.sleep(0.05)
    actions.write(CarAction(steer=0.0, gas=0.0, brake=1.0))

    before = max(out["speeds_before"][-10:], default=0.0)
    after = max(out["speeds_after"], default=0.0)
    out["speed_rose"] = after > before + 1.0
    ok = (out["frames"] >= args.frames and out["bad_frames"] == 0 and out["stamps_rise"]
          and out["speed_rose"])
    out["speeds_before"] = out["speeds_before"][-5:]
    out["speeds_after"] = out["speeds_after"][-5:]
    print(json.dumps(out))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
