#!/usr/bin/env python3
"""Drive the dropj simulator in lockstep from Python with eclipse-zenoh (pip install eclipse-zenoh).

Start a simulator first, e.g.
    dropj-simulator serve --env cr --envs 2 --group demo --instance sim0 --listen tcp/127.0.0.1:7460
then
    python3 examples/lockstep_client.py --connect tcp/127.0.0.1:7460 --group demo --instance sim0

Each request is a Zenoh query on dropj/<group>/simulator/<instance>/{reset,step} whose payload is
the CDR encoding (little endian, 4-byte header 00 01 00 00) of dropj_msgs/SimReset or SimStep and
whose attachment is the 12-byte dropj envelope ("DJ", protocol version u16, sequence u64).
Replies are SimResetReply / SimStepReply; an error reply carries a UTF-8 reason.
Prints one line per episode and a final JSON summary line.
"""
import argparse
import json
import math
import struct
import sys
import time

import zenoh

PROTOCOL_VERSION = 1
CDR_HEADER = b"\x00\x01\x00\x00"


def envelope(seq):
    return b"DJ" + struct.pack("<HQ", PROTOCOL_VERSION, seq)


class Writer:
    """Minimal XCDR1 little-endian writer (alignment relative to the payload after the header)."""

    def __init__(self):
        self.buf = bytearray()

    def _align(self, n):
        while len(self.buf) % n:
            self.buf.append(0)

    def u32(self, v):
        self._align(4)
        self.buf += struct.pack("<I", v)

    def u64(self, v):
        self._align(8)
        self.buf += struct.pack("<Q", v)

    def f32(self, v):
        self._align(4)
        self.buf += struct.pack("<f", v)

    def boolean(self, v):
        self.buf.append(1 if v else 0)

    def bytes(self):
        return CDR_HEADER + bytes(self.buf)


class Reader:
    def __init__(self, data):
        if data[:4] != CDR_HEADER:
            raise ValueError("not little-endian CDR")
        self.d = memoryview(data)[4:]
        self.p = 0

    def _align(self, n):
        self.p += (-self.p) % n

    def _take(self, fmt, size):
        self._align(size)
        (v,) = struct.unpack_from(fmt, self.d, self.p)
        self.p += size
        return v

    def u8(self):
        v = self.d[self.p]
        self.p += 1
        return v

    def boolean(self):
        return self.u8() != 0

    def u32(self):
        return self._take("<I", 4)

    def i32(self):
        return self._take("<i", 4)

    def u64(self):
        return self._take("<Q", 8)

    def f32(self):
        return self._take("<f", 4)

    def string(self):
        n = self.u32()
        s = bytes(self.d[self.p : self.p + n - 1]).decode()
        self.p += n
        return s

    def blob(self):
        n = self.u32()
        b = bytes(self.d[self.p : self.p + n])
        self.p += n
        return b

    def header(self):
        sec, nsec = self.i32(), self.u32()
        return {"stamp_ns": sec * 1_000_000_000 + nsec, "frame_id": self.string()}

    def image(self):
        h = self.header()
        height, width = self.u32(), self.u32()
        enc = self.string()
        self.u8()  # is_bigendian
        step = self.u32()
        data = self.blob()
        return {"header": h, "height": height, "width": width, "encoding": enc, "step": step, "data": data}

    def telemetry(self):
        t = {"header": self.header(), "env_index": self.u32(), "step": self.u32()}
        t.update(x=self.f32(), y=self.f32(), heading_rad=self.f32(), speed_mps=self.f32())
        t["action"] = (self.f32(), self.f32(), self.f32())
        t.update(reward=self.f32(), off_road=self.boolean(), tiles_visited=self.u32(), tiles_total=self.u32())
        return t

    def episode(self):
        e = {"header": self.header(), "kind": self.u8(), "env_index": self.u32(), "env_id": self.string()}
        e.update(seed=self.u64(), steps=self.u32(), end_reason=self.string())
        e.update(episode_return=self.f32(), grass_rate=self.f32(), chuckhole_rate=self.f32(), car_rate=self.f32())
        e["tiles_visited"] = self.u32()
        return e


class Simulator:
    def __init__(self, session, base, timeout):
        self.s, self.base, self.timeout, self.seq = session, base, timeout, 0

    def _query(self, topic, payload):
        self.seq += 1
        replies = self.s.get(f"{self.base}/{topic}", payload=payload, attachment=envelope(self.seq), timeout=self.timeout)
        for r in replies:
            if r.ok is not None:
                return r.ok.payload.to_bytes()
            raise RuntimeError(f"{topic} refused: {r.err.payload.to_bytes().decode(errors='replace')}")
        raise TimeoutError(f"no reply from {self.base}/{topic}")

    def reset(self, env_index, seed=None):
        w = Writer()
        w.u32(env_index)
        w.boolean(seed is not None)
        w.u64(seed or 0)
        r = Reader(self._query("reset", w.bytes()))
        out = {"env_index": r.u32(), "seed": r.u64(), "env_id": r.string(), "obs": r.image()}
        out["telemetry"] = r.telemetry()
        return out

    def step(self, env_index, steer, gas, brake):
        w = Writer()
        w.u32(env_index)
        for v in (steer, gas, brake):
            w.f32(v)
        r = Reader(self._query("step", w.bytes()))
        out = {"env_index": r.u32(), "reward": r.f32(), "terminated": r.boolean(), "truncated": r.boolean()}
        out["end_reason"] = r.string()
        out.update(succ=r.boolean(), crash=r.boolean(), chuck=r.boolean(), car=r.boolean())
        out["obs"] = r.image()
        out["telemetry"] = r.telemetry()
        out["episode"] = r.episode()
        return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447", help="Zenoh endpoint of the simulator or group")
    ap.add_argument("--group", default="default")
    ap.add_argument("--instance", default="simulator")
    ap.add_argument("--envs", type=int, default=1, help="envs to drive (indices 0..envs-1)")
    ap.add_argument("--episodes", type=int, default=1, help="episodes per env")
    ap.add_argument("--max-steps", type=int, default=1000, help="stop an episode early after this many steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=10.0)
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    session = zenoh.open(conf)
    sim = Simulator(session, f"dropj/{args.group}/simulator/{args.instance}", args.timeout)
    deadline = time.time() + args.timeout
    while True:  # wait for the simulator's queryables to be reachable
        try:
            sim.reset(0, args.seed)
            break
        except (TimeoutError, RuntimeError):
            if time.time() > deadline:
                raise
            time.sleep(0.2)

    summary = {"episodes": 0, "steps": 0, "rejected_nan": False}
    t0 = time.time()
    for ep in range(args.episodes):
        for i in range(args.envs):
            first = sim.reset(i, args.seed + 1000 * i + ep)
            assert first["obs"]["encoding"] == "rgb8" and first["telemetry"]["step"] == 0
            total, k = 0.0, 0
            while True:
                k += 1
                steer = math.sin(k * 0.05) * 0.5  # a weaving driver
                rep = sim.step(i, steer, 0.6, 0.0)
                total += rep["reward"]
                summary["steps"] += 1
                if rep["end_reason"] or k >= args.max_steps:
                    break
            print(f"env {i} episode {ep}: seed {first['seed']} steps {k} return {total:.0f} "
                  f"end {rep['end_reason'] or 'stopped'} frame {rep['obs']['width']}x{rep['obs']['height']}")
            summary["episodes"] += 1
    try:
        sim.step(0, float("nan"), 0.0, 0.0)
    except RuntimeError as e:
        summary["rejected_nan"] = "invalid action" in str(e)
    summary["steps_per_sec"] = round(summary["steps"] / (time.time() - t0), 1)
    print(json.dumps(summary))
    session.close()
    return 0 if summary["rejected_nan"] else 1


if __name__ == "__main__":
    sys.exit(main())
