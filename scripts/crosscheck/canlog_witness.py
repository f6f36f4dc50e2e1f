#!/usr/bin/env python3
"""python-can as the independent reader and writer of the rig's CAN logs (candump, ASC, BLF).

    canlog_witness.py gen OUT.log [--frames N] [--seed S]
        writes a candump log (`candump -l -x` layout) on two interfaces with standard and
        extended ids, remote frames, CAN FD frames (BRS, ESI), error frames and directions
    canlog_witness.py write IN.log OUT.asc|OUT.blf
        reads IN with python-can's CanutilsLogReader, writes OUT with its ASCWriter/BLFWriter
    canlog_witness.py compare A B --tol-s T
        reads A and B with python-can (CanutilsLogReader, ASCReader with absolute time stamps,
        BLFReader, by extension) and compares them frame by frame: time stamps within T seconds,
        channel (as python-can's channel2int numbers it), id, extended, remote, FD, BRS, ESI,
        error frame, DLC, data, direction (not for error frames: python-can's candump reader
        gives them no channel and ASC/BLF no direction). Prints a JSON summary; exit status 1
        on any mismatch.
"""
import argparse
import json
import random
import sys

import can
from can.util import channel2int


def reader(path):
    p = path.lower()
    if p.endswith(".log"):
        return can.CanutilsLogReader(path)
    if p.endswith(".asc"):
        return can.ASCReader(path, relative_timestamp=False)
    if p.endswith(".blf"):
        return can.BLFReader(path)
    raise SystemExit(f"{path}: not .log, .asc or .blf")


def gen(out, frames, seed):
    rng = random.Random(seed)
    t = 1_767_000_000_000_000 + rng.randrange(1_000_000)  # µs
    lines = []
    for k in range(frames):
        t += rng.randrange(50, 5000)
        iface = "vcan0" if rng.random() < 0.7 else "vcan1"
        d = " R" if rng.random() < 0.8 else " T"
        kind = k % 10
        if kind in (0, 1, 2):
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(9)))
            frame = f"{rng.randrange(0x800):03X}#{data.hex().upper()}"
        elif kind in (3, 4):
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(9)))
            frame = f"{rng.randrange(0x20000000):08X}#{data.hex().upper()}"
        elif kind == 5:
            ident = f"{rng.randrange(0x800):03X}" if rng.random() < 0.5 else f"{rng.randrange(0x20000000):08X}"
            frame = f"{ident}#R{rng.randrange(9)}"
        elif kind in (6, 7, 8):
            n = rng.choice([1, 2, 5, 8, 12, 16, 20, 24, 32, 48, 64])
            data = bytes(rng.randrange(256) for _ in range(n))
            ident = f"{rng.randrange(0x800):03X}" if rng.random() < 0.5 else f"{rng.randrange(0x20000000):08X}"
            flags = rng.randrange(4)  # BRS 1, ESI 2
            frame = f"{ident}##{flags:X}{data.hex().upper()}"
        else:
            # A bus error (CAN_ERR_FLAG | CAN_ERR_BUSERROR), as python-can reads and writes one.
            frame = "20000080#0000000000000000"
            d = ""
        lines.append(f"({t // 1_000_000}.{t % 1_000_000:06d}) {iface} {frame}{d}\n")
    with open(out, "w") as f:
        f.writelines(lines)
    print(json.dumps({"frames": frames, "file": out}))


def write(inp, out):
    with reader(inp) as r, can.Logger(out) as w:
        n = 0
        for m in r:
            w.on_message_received(m)
            n += 1
    print(json.dumps({"frames": n, "file": out}))


def key(m):
    return {
        "channel": None if m.is_error_frame else channel2int(m.channel),
        "id": None if m.is_error_frame else m.arbitration_id,
        "extended": None if m.is_error_frame else m.is_extended_id,
        "remote": m.is_remote_frame,
        "fd": m.is_fd,
        "brs": m.bitrate_switch,
        "esi": m.error_state_indicator,
        "error": m.is_error_frame,
        "dlc": None if m.is_error_frame else m.dlc,
        "data": "" if m.is_error_frame or m.is_remote_frame else bytes(m.data).hex(),
        "rx": None if m.is_error_frame else m.is_rx,
    }


def compare(a, b, tol):
    ma = list(reader(a))
    mb = list(reader(b))
    bad = []
    worst = 0.0
    for i, (x, y) in enumerate(zip(ma, mb)):
        dt = abs(x.timestamp - y.timestamp)
        worst = max(worst, dt)
        kx, ky = key(x), key(y)
        if dt > tol or kx != ky:
            bad.append({"index": i, "dt": dt, "a": kx, "b": ky})
    kinds = {
        "extended": sum(1 for m in ma if m.is_extended_id and not m.is_error_frame),
        "remote": sum(1 for m in ma if m.is_remote_frame),
        "fd": sum(1 for m in ma if m.is_fd),
        "brs": sum(1 for m in ma if m.bitrate_switch),
        "esi": sum(1 for m in ma if m.error_state_indicator),
        "error": sum(1 for m in ma if m.is_error_frame),
        "tx": sum(1 for m in ma if not m.is_rx),
    }
    ok = not bad and len(ma) == len(mb) and len(ma) > 0
    print(json.dumps({"ok": ok, "a": len(ma), "b": len(mb), "max_dt_s": worst,
                      "kinds": kinds, "mismatches": bad[:5]}))
    return 0 if ok else 1


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("gen")
    g.add_argument("out")
    g.add_argument("--frames", type=int, default=2000)
    g.add_argument("--seed", type=int, default=1)
    w = sub.add_parser("write")
    w.add_argument("inp")
    w.add_argument("out")
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    c.add_argument("--tol-s", type=float, required=True)
    args = ap.parse_args()
    if args.cmd == "gen":
        gen(args.out, args.frames, args.seed)
    elif args.cmd == "write":
        write(args.inp, args.out)
    else:
        sys.exit(compare(args.a, args.b, args.tol_s))


if __name__ == "__main__":
    main()
