#!/usr/bin/env python3
"""What a CAN gateway did to each message, from candump logs of its two sides.

    gateway_sides.py --dbc DBC --side-a A.log --side-b B.log --message NAME:FROM ...

A and B are `candump -L` logs (kernel receive times) of the two interfaces (with `-d`, the
frames candump itself missed are reported as `witness_drops`: a witness that missed frames
proves nothing). Each `NAME:FROM`
names a DBC message and the side it is sent on (`a` or `b`); its frames on the other side are
what the gateway delivered. Frames are paired in time order by their bytes: a delivered frame
equal to a sent one is forwarded (with its delay, receive minus send time); a delivered frame
that equals none but carries the alive counter of the next unpaired sent frame is that frame
altered (its signals decoded by cantools on both sides and their differences reported); a sent
frame that nothing delivered is dropped. Delivered frames that pair with nothing are counted
as extra.

Prints one JSON object: per message, counts, the altered signals' differences and the
forwarding delays (s). It uses only python-can's log reader and cantools, so it shares no code
with the gateway it judges.
"""

import argparse
import json
import os
import re
import statistics
import sys
import tempfile

import can
import cantools


def frames(path, tmpdir):
    """The data frames of a candump log, and the frames candump itself reported dropping (the
    `DROPCOUNT` lines of `candump -d`, which are not log lines)."""
    drops = 0
    clean = os.path.join(tmpdir, os.path.basename(path) + ".clean.log")
    with open(path) as src, open(clean, "w") as dst:
        for line in src:
            if line.startswith("DROPCOUNT"):
                m = re.search(r"dropped (\d+) CAN frame", line)
                drops += int(m.group(1)) if m else 1
            elif line.strip():
                dst.write(line)
    out = []
    with can.LogReader(clean) as reader:
        for m in reader:
            if m.is_error_frame or m.is_remote_frame:
                continue
            out.append((m.timestamp, m.arbitration_id, bytes(m.data)))
    return out, drops


def counter_of(db_msg, data):
    """The alive counter signal's raw value (the signal whose name ends in Counter), or None."""
    for s in db_msg.signals:
        if s.name.lower().endswith("counter"):
            try:
                return db_msg.decode(data, decode_choices=False, scaling=False)[s.name]
            except Exception:
                return None
    return None


def pair(db_msg, sent, delivered, horizon, time_signal=None):
    """Pairs delivered frames with sent ones (see the module's text). With `time_signal`, each
    pair is also listed as [that signal of the sent frame, delay, "forwarded" or "altered"]."""
    result = {"sent": len(sent), "delivered": len(delivered), "forwarded": 0, "altered": 0,
              "dropped": 0, "extra": 0, "differences": {}}
    used = [False] * len(sent)
    delays = []
    timeline = []
    dropped_at = []
    lo = 0
    for (tr, _, dr) in delivered:
        while lo < len(sent) and (used[lo] or sent[lo][0] < tr - horizon):
            lo += 1
        candidates = []
        j = lo
        while j < len(sent) and sent[j][0] <= tr + 1e-6:
            if not used[j]:
                candidates.append(j)
            j += 1
        # The latest candidate: frames with the same bytes (a steady command repeats itself
        # with every wrap of its alive counter) or the same counter lie a counter's wrap apart,
        # further than any forwarding delay.
        match = next((("forwarded", j) for j in reversed(candidates) if sent[j][2] == dr), None)
        if match is None:
            cr = counter_of(db_msg, dr)
            if cr is not None:
                match = next((("altered", j) for j in reversed(candidates)
                              if counter_of(db_msg, sent[j][2]) == cr), None)
        if match is None:
            result["extra"] += 1
            continue
        kind, j = match
        used[j] = True
        delays.append(tr - sent[j][0])
        if time_signal is not None:
            ts = db_msg.decode(sent[j][2], decode_choices=False)[time_signal]
            timeline.append([ts, tr - sent[j][0], kind])
        if kind == "forwarded":
            result["forwarded"] += 1
        else:
            result["altered"] += 1
            a = db_msg.decode(sent[j][2], decode_choices=False)
            b = db_msg.decode(dr, decode_choices=False)
            for name in a:
                d = b[name] - a[name]
                if d != 0 and not name.lower().endswith(("counter", "crc")):
                    result["differences"].setdefault(name, []).append(d)
    # Sent frames that nothing delivered, up to the horizon before the other log's end (a
    # frame sent later may have been on its way when the log stopped).
    end = delivered[-1][0] - horizon if delivered else float("inf")
    for k in range(len(sent)):
        if not used[k] and sent[k][0] <= end:
            result["dropped"] += 1
            dropped_at.append(sent[k][0])
    delays.sort()
    q = lambda p: delays[min(len(delays) - 1, int(p * len(delays)))] if delays else None
    result["delay"] = {"n": len(delays), "p50": q(0.5), "p99": q(0.99),
                       "max": delays[-1] if delays else None}
    result["delays"] = delays
    result["differences"] = {k: {"n": len(v), "median": statistics.median(v),
                                 "min": min(v), "max": max(v)}
                             for k, v in result["differences"].items()}
    result["dropped_span"] = [min(dropped_at), max(dropped_at)] if dropped_at else None
    if time_signal is not None:
        result["timeline"] = timeline
    return result


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dbc", required=True)
    ap.add_argument("--side-a", required=True)
    ap.add_argument("--side-b", required=True)
    ap.add_argument("--message", action="append", required=True, metavar="NAME:FROM[:SIGNAL]",
                    help="a message, the side it is sent on, and optionally a signal of it that "
                    "carries the sender's time: each pair is then listed by that time")
    ap.add_argument("--horizon", type=float, default=1.0,
                    help="longest forwarding delay considered (s)")
    args = ap.parse_args()
    db = cantools.database.load_file(args.dbc, strict=True)
    with tempfile.TemporaryDirectory() as tmp:
        (fa, da), (fb, dbb) = frames(args.side_a, tmp), frames(args.side_b, tmp)
    logs = {"a": fa, "b": fb}
    out = {"witness_drops": {"a": da, "b": dbb}}
    for spec in args.message:
        name, _, rest = spec.partition(":")
        side, _, time_signal = rest.partition(":")
        if side not in ("a", "b"):
            sys.exit(f"--message {spec}: the side must be a or b")
        msg = db.get_message_by_name(name)
        other = "b" if side == "a" else "a"
        sent = [f for f in logs[side] if f[1] == msg.frame_id]
        delivered = [f for f in logs[other] if f[1] == msg.frame_id]
        if time_signal and time_signal not in [sg.name for sg in msg.signals]:
            sys.exit(f"--message {spec}: {name} has no signal {time_signal}")
        out[name] = pair(msg, sent, delivered, args.horizon, time_signal or None)
    json.dump(out, sys.stdout)
    print()


if __name__ == "__main__":
    main()
