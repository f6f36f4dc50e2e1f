#!/usr/bin/env python3
"""Forwarding latency of a CAN gateway from vcan0 to vcan1, for scripts/bench/gateway.sh.

  gateway_latency.py record --out FILE IFACE...
      Opens one raw CAN socket per interface with kernel receive stamps (SO_TIMESTAMPNS) and a
      large receive queue (SO_RCVBUFFORCE, root), prints "ready", then sleeps until its
      standard input closes, and only then drains the queues into FILE. It does not run while
      frames are measured, so it takes no CPU from the gateway under test (one vCPU in the
      VM). The stamp is the kernel's, taken as the frame enters the interface's receive path
      (netif_rx, with net.core.netdev_tstamp_prequeue=1): on vcan0 when cangen's frame loops
      back, on vcan1 when the gateway's copy does. FILE has one line per frame,
      "IFACE T_NS ID DATA" (id and data in hex), then "# dropped IFACE N" per interface.

  gateway_latency.py analyze --raw DIR --out DIR [--floor 1.5] [--id 555]
      Reads the phases gateway.sh recorded (DIR/NN-VARIANT/{frames.txt,phase.json,...}), pairs
      each frame of the fixed id on vcan0 with the one carrying the same payload (cangen -D i:
      a 64-bit little-endian counter) on vcan1, and reports the latency (vcan1 stamp minus
      vcan0 stamp) per variant: p50, p99, max, and the ratios of each rig variant to cangw.
      For the rig gateway only frames that reached vcan0 after its Start frame count (it reads
      vcan0 in order, so those went through its after-start path, the fault model).
      Writes DIR/report.json and DIR/summary.md and prints the summary. Exit status 1 when a
      rig variant's p99 ratio is above the floor, 0 otherwise, 2 on bad or missing input.

Standard library only.
"""
import argparse
import json
import os
import select
import socket
import struct
import sys

SO_TIMESTAMPNS = 35  # == SCM_TIMESTAMPNS
SO_RCVBUFFORCE = 33
SO_RXQ_OVFL = 40
RIG_CONTROL_ID = 0x120  # RigControl, BO_ 288 in protocol/ifoc.dbc
EXIT_ABOVE_FLOOR = 1
EXIT_BAD_INPUT = 2


class BadInput(Exception):
    pass


# --- record -------------------------------------------------------------------------------

def open_stamped(iface, queue_bytes):
    s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    try:
        s.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, queue_bytes)
    except OSError:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, queue_bytes)
    s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    s.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
    s.bind((iface,))
    return s


def drain(sock, iface, out):
    """Writes every queued frame; returns (frames, dropped)."""
    n, dropped = 0, 0
    anc = socket.CMSG_SPACE(16) + socket.CMSG_SPACE(4)
    while True:
        try:
            data, ancdata, _flags, _addr = sock.recvmsg(16, anc, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return n, dropped
        t_ns = None
        for level, kind, payload in ancdata:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(payload) >= 16:
                sec, nsec = struct.unpack("qq", payload[:16])
                t_ns = sec * 1_000_000_000 + nsec
            elif level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(payload) >= 4:
                dropped = struct.unpack("I", payload[:4])[0]
        if len(data) != 16 or t_ns is None:
            continue
        can_id, dlc = struct.unpack("=IB", data[:5])
        out.write(f"{iface} {t_ns} {can_id & 0x1FFFFFFF:x} {data[8:8 + min(dlc, 8)].hex()}\n")
        n += 1


def record(args):
    socks = [(iface, open_stamped(iface, args.queue_bytes)) for iface in args.ifaces]
    print("ready", flush=True)
    # Sleep until stdin closes; frames wait in the kernel's queues meanwhile.
    while True:
        r, _, _ = select.select([sys.stdin], [], [])
        if r and not os.read(sys.stdin.fileno(), 4096):
            break
    tmp = args.out + ".tmp"
    with open(tmp, "w") as out:
        for iface, s in socks:
            n, dropped = drain(s, iface, out)
            out.write(f"# dropped {iface} {dropped}\n")
            print(f"record: {iface}: {n} frames, {dropped} dropped by the kernel", file=sys.stderr)
    os.replace(tmp, args.out)
    return 0


# --- analyze ------------------------------------------------------------------------------

def quantile(sorted_xs, q):
    """Linear interpolation between closest ranks (numpy's default)."""
    if not sorted_xs:
        return None
    pos = q * (len(sorted_xs) - 1)
    lo = int(pos)
    hi = min(lo + 1, len(sorted_xs) - 1)
    return sorted_xs[lo] + (sorted_xs[hi] - sorted_xs[lo]) * (pos - lo)


def stats_us(lat_ns):
    xs = sorted(lat_ns)
    if not xs:
        return {"count": 0, "p50_us": None, "p90_us": None, "p99_us": None, "max_us": None,
                "mean_us": None}
    r = lambda v: round(v / 1000.0, 1)
    return {
        "count": len(xs),
        "p50_us": r(quantile(xs, 0.5)),
        "p90_us": r(quantile(xs, 0.9)),
        "p99_us": r(quantile(xs, 0.99)),
        "max_us": r(xs[-1]),
        "mean_us": r(sum(xs) / len(xs)),
    }


def read_frames(path):
    frames = {}
    dropped = {}
    with open(path) as f:
        for lineno, line in enumerate(f, 1):
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "#":
                if len(parts) == 4 and parts[1] == "dropped":
                    dropped[parts[2]] = int(parts[3])
                continue
            if len(parts) not in (3, 4):
                raise BadInput(f"{path}:{lineno}: not 'IFACE T_NS ID DATA': {line.strip()!r}")
            try:
                iface, t_ns, can_id = parts[0], int(parts[1]), int(parts[2], 16)
            except ValueError:
                raise BadInput(f"{path}:{lineno}: bad number in {line.strip()!r}")
            data = parts[3] if len(parts) == 4 else ""
            frames.setdefault(iface, []).append((t_ns, can_id, data))
    return frames, dropped


def analyze_phase(d, default_id):
    meta_path = os.path.join(d, "phase.json")
    frames_path = os.path.join(d, "frames.txt")
    for p in (meta_path, frames_path):
        if not os.path.isfile(p):
            raise BadInput(f"missing {p}")
    with open(meta_path) as f:
        try:
            meta = json.load(f)
        except json.JSONDecodeError as e:
            raise BadInput(f"{meta_path}: {e}")
    frames, dropped = read_frames(frames_path)
    src, dst = meta.get("src", "vcan0"), meta.get("dst", "vcan1")
    try:
        src_id = int(str(meta.get("src_id", f"{default_id:x}")), 16)
        dst_id = int(str(meta.get("dst_id", f"{default_id:x}")), 16)
    except ValueError:
        raise BadInput(f"{meta_path}: bad src_id/dst_id")
    a = frames.get(src, [])
    b = frames.get(dst, [])
    kind = meta.get("kind")
    cut_ns = None
    notes = []
    if kind == "rig":
        starts_a = [t for t, i, _ in a if i == RIG_CONTROL_ID]
        starts_b = [t for t, i, _ in b if i == RIG_CONTROL_ID]
        if not starts_a:
            raise BadInput(f"{d}: no RigControl frame on {src}: the Start was not sent")
        if not starts_b:
            notes.append(f"the Start frame did not reach {dst}: the gateway did not forward it")
        cut_ns = starts_a[0]
    sent = {}
    dup_a = 0
    for t, i, data in a:
        if i != src_id:
            continue
        if data in sent:
            dup_a += 1
            continue
        sent[data] = t
    got = {}
    dup_b = 0
    for t, i, data in b:
        if i != dst_id:
            continue
        if data in got:
            dup_b += 1
            continue
        got[data] = t
    lat = []
    before_cut = 0
    lost = 0
    for data, t0 in sent.items():
        if cut_ns is not None and t0 <= cut_ns:
            before_cut += 1
            continue
        t1 = got.get(data)
        if t1 is None:
            lost += 1
            continue
        lat.append(t1 - t0)
    unmatched_b = sum(1 for data in got if data not in sent)
    gw_summary = None
    gw_path = os.path.join(d, "gateway.json")
    if os.path.isfile(gw_path):
        with open(gw_path) as f:
            text = f.read().strip()
        for line in text.splitlines():
            line = line.strip()
            if line.startswith("{"):
                try:
                    gw_summary = json.loads(line)
                except json.JSONDecodeError:
                    notes.append("the gateway's summary is not JSON")
        if gw_summary is not None and not gw_summary.get("started"):
            notes.append("the gateway reports started=false")
    gw_stderr = None
    err_path = os.path.join(d, "gateway.stderr")
    if os.path.isfile(err_path):
        with open(err_path) as f:
            gw_stderr = [l.rstrip("\n") for l in f if l.strip()]
    if dup_a or dup_b:
        notes.append(f"duplicate payloads: {dup_a} on {src}, {dup_b} on {dst}")
    if any(dropped.values()):
        notes.append(f"kernel drops on the recorder's sockets: {dropped}")
    return {
        "phase": os.path.basename(d),
        "variant": meta.get("variant"),
        "kind": kind,
        "round": meta.get("round"),
        "command": meta.get("command"),
        "cangen": meta.get("cangen"),
        "route": f"{src} id {src_id:x} -> {dst} id {dst_id:x}",
        "sent": len(sent),
        "before_start": before_cut,
        "measured": len(lat),
        "lost": lost,
        "unmatched_on_dst": unmatched_b,
        "recorder_drops": dropped,
        "latency": stats_us(lat),
        "gateway_summary": gw_summary,
        "gateway_stderr": gw_stderr,
        "cangw_list": meta.get("cangw_list"),
        "wall_s": meta.get("wall_s"),
        "notes": notes,
        "_lat_ns": lat,
    }


def ratio(a, b):
    if a is None or b is None or b == 0:
        return None
    return round(a / b, 2)


def analyze(args):
    raw = args.raw
    if not os.path.isdir(raw):
        raise BadInput(f"no folder {raw}")
    phase_dirs = sorted(
        os.path.join(raw, n) for n in os.listdir(raw) if os.path.isdir(os.path.join(raw, n))
    )
    if not phase_dirs:
        raise BadInput(f"no phases under {raw}")
    env = {}
    env_path = os.path.join(raw, "env.json")
    if os.path.isfile(env_path):
        with open(env_path) as f:
            env = json.load(f)
    phases = [analyze_phase(d, args.id) for d in phase_dirs]
    variants = []
    for p in phases:
        if p["variant"] not in variants:
            variants.append(p["variant"])
    if "cangw" not in variants:
        raise BadInput("no cangw phase: nothing to compare with")
    per_variant = {}
    for v in variants:
        ps = [p for p in phases if p["variant"] == v]
        lat = [x for p in ps for x in p["_lat_ns"]]
        if not lat:
            raise BadInput(f"variant {v}: no frame was forwarded")
        per_variant[v] = {
            "kind": ps[0]["kind"],
            "command": ps[0]["command"],
            "route": ps[0]["route"],
            "checked": ps[0]["kind"] == "rig",
            "phases": [p["phase"] for p in ps],
            "sent": sum(p["sent"] for p in ps),
            "before_start": sum(p["before_start"] for p in ps),
            "measured": sum(p["measured"] for p in ps),
            "lost": sum(p["lost"] for p in ps),
            "latency": stats_us(lat),
            "per_round": {str(p["round"]): p["latency"] for p in ps},
        }
    base = per_variant["cangw"]["latency"]
    checks = []
    for v in variants:
        if v == "cangw":
            continue
        lv = per_variant[v]["latency"]
        r50 = ratio(lv["p50_us"], base["p50_us"])
        r99 = ratio(lv["p99_us"], base["p99_us"])
        per_variant[v]["ratio_to_cangw"] = {"p50": r50, "p99": r99,
                                            "max": ratio(lv["max_us"], base["max_us"])}
        # Ratio per round (each rig phase against the cangw phase of its round).
        rounds = {}
        for p in phases:
            if p["variant"] != v:
                continue
            c = next((q for q in phases if q["variant"] == "cangw" and q["round"] == p["round"]), None)
            if c:
                rounds[str(p["round"])] = {
                    "p50": ratio(p["latency"]["p50_us"], c["latency"]["p50_us"]),
                    "p99": ratio(p["latency"]["p99_us"], c["latency"]["p99_us"]),
                }
        per_variant[v]["ratio_to_cangw_per_round"] = rounds
        if per_variant[v]["kind"] == "rig" and "raw-echo" in per_variant:
            le = per_variant["raw-echo"]["latency"]
            per_variant[v]["ratio_to_raw_echo"] = {"p50": ratio(lv["p50_us"], le["p50_us"]),
                                                   "p99": ratio(lv["p99_us"], le["p99_us"])}
        if per_variant[v]["kind"] != "rig":
            continue
        ok = r99 is not None and r99 <= args.floor
        checks.append({"variant": v, "p99_ratio": r99, "floor": args.floor, "ok": ok})
    problems = []
    for p in phases:
        if p["lost"]:
            problems.append(f"{p['phase']}: {p['lost']} of {p['sent'] - p['before_start']} frames not forwarded")
        for n in p["notes"]:
            problems.append(f"{p['phase']}: {n}")
    for p in phases:
        del p["_lat_ns"]
    report = {
        "benchmark": "gateway forwarding latency vcan0 -> vcan1",
        "method": "kernel receive stamps (SO_TIMESTAMPNS) of each frame on vcan0 and on vcan1, "
                  "one recorder process that sleeps while frames flow and reads its queues after "
                  "each phase; latency = stamp on vcan1 - stamp on vcan0, frames paired by "
                  "payload (cangen -D i)",
        "env": env,
        "floor_p99_ratio": args.floor,
        "variants": per_variant,
        "checks": checks,
        "phases": phases,
        "problems": problems,
        "ok": all(c["ok"] for c in checks),
    }
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "report.json"), "w") as f:
        json.dump(report, f, indent=2)
        f.write("\n")
    md = summary_md(report)
    with open(os.path.join(args.out, "summary.md"), "w") as f:
        f.write(md)
    sys.stdout.write(md)
    return 0 if report["ok"] else EXIT_ABOVE_FLOOR


def fmt(v, unit=""):
    return "–" if v is None else f"{v:g}{unit}"


def summary_md(rep):
    env = rep.get("env", {})
    lines = ["# Gateway forwarding latency, vcan0 → vcan1", ""]
    where = env.get("where", "?")
    pre = env.get("preempt", "?")
    if "(" in pre and ")" in pre:
        pre = pre[pre.index("(") + 1:pre.index(")")]
    env = dict(env, preempt=pre)
    lines.append(f"Environment: {where}; kernel {env.get('kernel', '?')}; "
                 f"preemption {env.get('preempt', '?')}; clocksource {env.get('clocksource', '?')}; "
                 f"Meltdown: {env.get('meltdown', '?')}; "
                 f"{env.get('frames', '?')} frames per phase from `{env.get('cangen', 'cangen')}`, "
                 f"phases in the order {', '.join(env.get('order', []))}.")
    lines.append("")
    lines.append("Latency from the frame's arrival on the source to its copy's arrival on the "
                 "destination (kernel receive stamps); ratios to cangw:")
    lines.append("")
    lines.append("| variant | frames | p50 µs | p99 µs | max µs | p50 ratio | p99 ratio | per round p99 ratio |")
    lines.append("|---|---|---|---|---|---|---|---|")
    for v, s in rep["variants"].items():
        l = s["latency"]
        r = s.get("ratio_to_cangw", {})
        pr = s.get("ratio_to_cangw_per_round", {})
        prs = ", ".join(f"{k}: {fmt(x['p99'])}" for k, x in pr.items()) or "–"
        lines.append(f"| {v} | {s['measured']} | {fmt(l['p50_us'])} | {fmt(l['p99_us'])} | "
                     f"{fmt(l['max_us'])} | {fmt(r.get('p50')) if v != 'cangw' else '1'} | "
                     f"{fmt(r.get('p99')) if v != 'cangw' else '1'} | {prs if v != 'cangw' else '–'} |")
    lines.append("")
    lines.append("Variants:")
    for v, s in rep["variants"].items():
        extra = ""
        if "ratio_to_raw_echo" in s:
            re_ = s["ratio_to_raw_echo"]
            extra = f"; to raw-echo p50 {fmt(re_['p50'])}, p99 {fmt(re_['p99'])}"
        role = "checked against the floor" if s["checked"] else (
            "the baseline" if v == "cangw" else "a reference (the userspace floor), not checked")
        lines.append(f"- `{v}` ({s['route']}; {role}{extra}): `{s['command']}`")
    gw_lines = []
    for p in rep["phases"]:
        g = p.get("gateway_summary")
        if g:
            fw = g.get("forward_us") or {}
            sched = "; ".join(p.get("gateway_stderr") or []) or "no scheduling option"
            gw_lines.append(f"- {p['phase']}: its own read→send `forward_us` p50 {fmt(fw.get('p50'))}, "
                            f"p99 {fmt(fw.get('p99'))}, max {fmt(fw.get('max'))} µs over "
                            f"{fw.get('count', '?')} frames; before_start {g.get('before_start')}; "
                            f"send_errors {g.get('send_errors')} ({sched})")
    if gw_lines:
        lines.append("")
        lines.append("The rig gateway's own `forward_us` (from reading a frame to the return of its "
                     "send, 1 µs buckets, upper edges). The send's return comes after the vcan1 stamp "
                     "(the write goes on to deliver the copy to vcan1's sockets), so the latency "
                     "above minus this is a lower bound on the time from the frame's arrival to the "
                     "gateway's read (wake-up, scheduling, ppoll):")
        lines.extend(gw_lines)
    lines.append("")
    for c in rep["checks"]:
        verdict = "ok" if c["ok"] else "ABOVE THE FLOOR"
        echo = rep["variants"][c["variant"]].get("ratio_to_raw_echo")
        ref = (f"; against raw-echo, the userspace floor: p50 {fmt(echo['p50'])}, p99 {fmt(echo['p99'])}"
               if echo else "")
        lines.append(f"- {c['variant']}: p99 ratio to cangw {fmt(c['p99_ratio'])} (floor {c['floor']:g}): "
                     f"{verdict}{ref}")
    lines.append("")
    lines.append("cangw forwards in the kernel's receive softirq, in the sender's own context; the "
                 "rig gateway is a process that must be woken and scheduled for each frame, so the "
                 "comparison favours the kernel. Inside the emulated VM every figure is slow; only "
                 "the ratios, measured in the same boot, mean something.")
    if rep["problems"]:
        lines.append("")
        lines.append("Problems:")
        lines.extend(f"- {p}" for p in rep["problems"])
    lines.append("")
    return "\n".join(lines)


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("--out", required=True)
    r.add_argument("--queue-bytes", type=int, default=64 << 20)
    r.add_argument("ifaces", nargs="+")
    a = sub.add_parser("analyze")
    a.add_argument("--raw", required=True)
    a.add_argument("--out", required=True)
    a.add_argument("--floor", type=float, default=1.5)
    a.add_argument("--id", type=lambda s: int(s, 16), default=0x555)
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:
        return EXIT_BAD_INPUT if e.code else 0
    try:
        if args.cmd == "record":
            return record(args)
        return analyze(args)
    except BadInput as e:
        print(f"gateway_latency.py: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
