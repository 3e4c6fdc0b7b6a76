"""A stand-in ROS 2 robot for the bridge's deployment test (services/ros2-bridge/tests/deploy.rs),
on Eclipse Cyclone DDS (the `cyclonedds` package), independent of RustDDS.

It replays the simulator's frames from a recording (the `obs` channel of an MCAP file) as its
camera, `sensor_msgs/Image` in `bgr8` (so that the bridge converts), at --rate Hz for --secs
seconds, and counts the commands that come back through the bridge from the MPC controller:
`dropj_msgs/CarAction` and `geometry_msgs/Twist`. Then it stops its camera and waits for the
controller's watchdog: a CarAction with no gas and the brake on. One JSON line; exit 0 when the
commands came at >= --min-hz and the watchdog braked within 1 s.
"""

import argparse
import glob
import json
import struct
import sys
import time
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float32, float64, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from mcap.reader import make_reader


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
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3
    angular: Vector3


def frames_of(bag: str, limit: int = 300):
    """(width, height, rgb bytes) of the recording's Image messages, parsed from plain CDR LE."""
    out = []
    with open(bag, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages():
            if schema is None or schema.name != "sensor_msgs/msg/Image":
                continue
            b, o = msg.data, 4 + 8  # encapsulation, stamp

            def string(o):
                n = struct.unpack_from("<I", b, o)[0]
                return b[o + 4:o + 4 + n - 1].decode(), o + 4 + n

            def align(o, a):
                return o + (-(o - 4)) % a

            _frame_id, o = string(o)
            o = align(o, 4)
            height, width = struct.unpack_from("<II", b, o)
            encoding, o = string(o + 8)
            o = align(o + 1, 4)  # is_bigendian
            step, n = struct.unpack_from("<II", b, o)
            data = b[o + 8:o + 8 + n]
            if encoding == "rgb8" and step == 3 * width:
                out.append((width, height, data))
            if len(out) >= limit:
                break
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--bag", required=True, help="folder or MCAP file with sensor_msgs/Image frames")
    ap.add_argument("--camera", default="/camera/image_raw")
    ap.add_argument("--action", default="/dropj/robot0/action")
    ap.add_argument("--twist", default="/cmd_vel")
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--secs", type=float, default=10.0)
    ap.add_argument("--min-hz", type=float, default=45.0)
    args = ap.parse_args()

    bag = args.bag if args.bag.endswith(".mcap") else sorted(glob.glob(args.bag + "/*.mcap"))[0]
    frames = frames_of(bag)
    if not frames:
        print(json.dumps({"error": f"no rgb8 frames in {bag}"}))
        return 1

    cdr = Policy.DataRepresentation(use_cdrv0_representation=True)
    best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1), cdr)
    reliable = Qos(Policy.Reliability.Reliable(duration(1)), Policy.History.KeepAll, cdr)
    dp = DomainParticipant(args.domain)
    camera = DataWriter(dp, Topic(dp, "rt" + args.camera, Image), qos=best_effort)
    actions = DataReader(dp, Topic(dp, "rt" + args.action, CarAction), qos=reliable)
    twists = DataReader(dp, Topic(dp, "rt" + args.twist, Twist), qos=reliable)

    # Wait until the bridge reads the camera (discovery), at most 10 s.
    t0 = time.monotonic()
    while not camera.get_matched_subscriptions() and time.monotonic() - t0 < 10:
        time.sleep(0.05)

    period = 1.0 / args.rate
    start = time.monotonic()
    warm = start + 1.0  # the first second is start-up: not counted
    counted, twist_count, seq = 0, 0, 0
    last_action = None
    next_t = start
    while time.monotonic() < start + args.secs:
        now = time.monotonic()
        if now >= next_t:
            w, h, rgb = frames[seq % len(frames)]
            bgr = bytearray(len(rgb))
            bgr[0::3], bgr[1::3], bgr[2::3] = rgb[2::3], rgb[1::3], rgb[0::3]
            stamp = time.time_ns()
            camera.write(Image(
                header=Header(Time(stamp // 10**9, stamp % 10**9), "camera"),
                height=h, width=w, encoding="bgr8", is_bigendian=0, step=3 * w,
                data=list(bgr)))
            seq += 1
            next_t += period
        for a in actions.take(N=64):
            if isinstance(a, CarAction):
                last_action = a
                if time.monotonic() >= warm:
                    counted += 1
        for t in twists.take(N=64):
            if isinstance(t, Twist) and time.monotonic() >= warm:
                twist_count += 1
        time.sleep(0.001)
    window = time.monotonic() - warm

    # Camera off: the watchdog must brake (no gas, brake on) within a second.
    stopped = time.monotonic()
    braked_after = None
    while time.monotonic() < stopped + 2.0 and braked_after is None:
        for a in actions.take(N=64):
            if isinstance(a, CarAction) and a.gas == 0.0 and a.brake >= 0.5:
                braked_after = time.monotonic() - stopped
                break
        time.sleep(0.005)

    hz = counted / window
    out = {
        "frames_sent": seq,
        "frame_size": f"{frames[0][0]}x{frames[0][1]}",
        "action_hz": round(hz, 1),
        "twist_hz": round(twist_count / window, 1),
        "last_action": None if last_action is None else
        [round(last_action.steer, 3), round(last_action.gas, 3), round(last_action.brake, 3)],
        "braked_after_s": None if braked_after is None else round(braked_after, 3),
    }
    print(json.dumps(out))
    ok = hz >= args.min_hz and braked_after is not None and braked_after <= 1.0
    return 0 if ok else 1


def duration(seconds: float) -> int:
    return int(seconds * 1e9)


if __name__ == "__main__":
    sys.exit(main())
