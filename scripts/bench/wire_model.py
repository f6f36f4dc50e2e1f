#!/usr/bin/env python3
"""The wire-model benchmark's analysis, for scripts/bench/wire.sh.

  wire_model.py analyze --raw DIR --out DIR [--max-error 0.10]
      Reads the phases wire.sh recorded (DIR/NN-PHASE/{frames.txt,phase.json,gateway.json,
      canbusload.txt}) and, per phase:
      - counts every frame's bits with the independent witness scripts/witness/can_bits.py
        (stuffed length, intermission included);
      - predicts each frame's delivery by running the bus model offline (`schedule` below, the
        rules of rig/src/experiment/wire.rs re-implemented: one bus, per-sender FIFOs, arbitration among
        the heads offered by the start instant, delivery at start + (bits - 3) bit times, bus
        free at start + bits bit times) on the run clock, with each frame offered at its vcan0
        stamp: t = (stamp - stamp of the rig's Start on vcan0) * time_scale. Every frame here
        comes from vcan0, one sender in the gateway's view, so arbitration is FIFO order;
      - compares, per frame, the measured delay (vcan1 stamp - vcan0 stamp) * time_scale with
        the predicted one: quantiles of both, of the relative error per frame, and the error
        of the p50s, (measured p50 - predicted p50) / predicted p50;
      - compares the bus load: the gateway's `wire.load` (busy time over its run, `span_s`)
        with the bits of the frames recorded on vcan1 over the same span, and the load while
        the traffic ran, measured and predicted; canbusload's readings when it ran.
      Writes DIR/report.json and DIR/summary.md and prints the summary. Exit status 1 when a
      phase's |p50 error| (or, in a phase of several ids, one id's) is above --max-error, 0
      otherwise, 2 on bad or missing input.

  wire_model.py selftest
      Checks `schedule` on hand-made cases and the witness import.

Standard library only.
"""
import argparse
import collections
import importlib.util
import json
import math
import os
import re
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import gateway_latency as gl  # noqa: E402  (read_frames, quantile, BadInput)

RIG_CONTROL_ID = gl.RIG_CONTROL_ID
EXIT_ABOVE = 1
EXIT_BAD_INPUT = 2
BadInput = gl.BadInput


def load_witness():
    path = os.path.join(HERE, "..", "witness", "can_bits.py")
    spec = importlib.util.spec_from_file_location("can_bits", path)
    if spec is None or spec.loader is None:
        raise BadInput(f"cannot load the witness {path}")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


WITNESS = load_witness()


def frame_bits(can_id, data_hex):
    """The witness's count: bits on the wire, stuff bits and the 3-bit intermission included."""
    return WITNESS.frame_bits(can_id, bytes.fromhex(data_hex))[0]


# --- the bus model, offline ---------------------------------------------------------------

def schedule(offers, bitrate, limit=None):
    """The wire model of rig/src/experiment/wire.rs, run over a list of offers.

    offers: list of (t, sender, can_id, bits), t in seconds. Each sender is one FIFO: its
    frames go out in the order offered, whatever their ids. Returns, per offer (same index),
    (start, at) -- the start of its SOF and its delivery at start + (bits - 3) bit times -- or
    None when it was dropped. The bus is free again at start + bits bit times. When the bus is
    free and frames wait, the next transmission starts at max(bus free, earliest head offer);
    among the heads offered by then the lowest 11-bit id wins, then the lowest sender, then the
    earlier offer. Offers are taken in time order and, as `rig gateway` does (it pumps the wire
    to a frame's time before offering it), every transmission starting at or before an offer's
    time is committed first; a sender with `limit` frames waiting (the one on the bus not
    counted) drops the offer. Error frames are not modelled (the benchmark has none).
    """
    bt = 1.0 / bitrate
    queues = {}
    out = [None] * len(offers)
    free = -math.inf

    def commit_until(t):
        nonlocal free
        while True:
            heads = [(s, q[0]) for s, q in queues.items() if q]
            if not heads:
                return
            start = max(free, min(offers[i][0] for _, i in heads))
            if start > t:
                return
            _, s, i = min((offers[i][2] & 0x7FF, s, i) for s, i in heads if offers[i][0] <= start)
            queues[s].popleft()
            bits = offers[i][3]
            out[i] = (start, start + (bits - 3) * bt)
            free = start + bits * bt

    for i in sorted(range(len(offers)), key=lambda k: offers[k][0]):
        t, sender = offers[i][0], offers[i][1]
        commit_until(t)
        q = queues.setdefault(sender, collections.deque())
        if limit is None or len(q) < limit:
            q.append(i)
    commit_until(math.inf)
    return out


def selftest():
    bt = 1 / 500_000.0
    # Idle bus: delivery after bits - 3.
    r = schedule([(0.0, 0, 0x555, 120), (1.0, 0, 0x555, 110)], 500_000)
    assert r[0] == (0.0, 117 * bt) and r[1] == (1.0, 1.0 + 107 * bt), r
    # One sender, back to back: FIFO whatever the ids; each starts when the bus is free.
    r = schedule([(0.0, 0, 0x300, 100), (0.0, 0, 0x001, 50), (0.0, 0, 0x200, 60)], 500_000)
    assert [round(s / bt) for s, _ in r] == [0, 100, 150], r
    # Two senders: arbitration among the heads by id once the bus is free.
    r = schedule([(0.0, 0, 0x300, 100), (10 * bt, 1, 0x001, 50), (20 * bt, 0, 0x002, 50)], 500_000)
    assert [round(s / bt) for s, _ in r] == [0, 100, 150], r
    r = schedule([(0.0, 0, 0x300, 100), (10 * bt, 0, 0x002, 50), (20 * bt, 1, 0x001, 50)], 500_000)
    assert [round(s / bt) for s, _ in r] == [0, 150, 100], r
    # A queue limit: two waiting besides the one on the bus; the rest is dropped, and a frame
    # offered once the bus has taken one more is accepted again.
    r = schedule([(0.0, 0, 0x555, 100)] * 5 + [(150 * bt, 0, 0x555, 100)], 500_000, limit=2)
    assert [None if x is None else round(x[0] / bt) for x in r] == [0, 100, 200, None, None, 300], r
    # A head offered after the bus frees does not take part in that arbitration.
    r = schedule([(0.0, 0, 0x300, 100), (0.0, 0, 0x300, 100), (150 * bt, 1, 0x000, 50)], 500_000)
    assert [round(s / bt) for s, _ in r] == [0, 100, 200], r
    # The witness agrees with the vectors pinned in rig/src/experiment/wire.rs.
    assert frame_bits(0x000, "") == 53 and frame_bits(0x7FF, "") == 50
    assert frame_bits(0x100, "00" * 8) == 126 and frame_bits(0x123, "1122334455667788") == 112
    print("wire_model.py selftest: ok")
    return 0


# --- statistics ---------------------------------------------------------------------------

def qstats(xs, scale=1.0, nd=2):
    """Quantiles of xs (times scale), rounded."""
    xs = sorted(x * scale for x in xs)
    if not xs:
        return {"count": 0}
    r = lambda v: round(v, nd)
    return {"count": len(xs), "min": r(xs[0]), "p1": r(gl.quantile(xs, 0.01)),
            "p50": r(gl.quantile(xs, 0.5)), "p90": r(gl.quantile(xs, 0.9)),
            "p99": r(gl.quantile(xs, 0.99)), "max": r(xs[-1]), "mean": r(sum(xs) / len(xs))}


def rel(a, b):
    return None if a is None or b in (None, 0) else (a - b) / b


def rnd(v, nd=4):
    return None if v is None else round(v, nd)


# --- one phase ----------------------------------------------------------------------------

def read_gateway(d, notes):
    p = os.path.join(d, "gateway.json")
    if not os.path.isfile(p):
        raise BadInput(f"missing {p}")
    summary = None
    with open(p) as f:
        for line in f:
            line = line.strip()
            if line.startswith("{"):
                try:
                    summary = json.loads(line)
                except json.JSONDecodeError:
                    notes.append("the gateway's summary is not JSON")
    if summary is None:
        raise BadInput(f"{p}: no JSON summary")
    if not summary.get("started"):
        notes.append("the gateway reports started=false")
    if summary.get("wire") is None:
        raise BadInput(f"{p}: no `wire` in the summary: was the setup's bitrate taken?")
    return summary


CBL_LINE = re.compile(r"^\s*(\S+)@(\d+)\s+(\d+)\s+(\d+)\s+(\d+)\s+(\d+)%")


def read_canbusload(path):
    """Intervals of canbusload's output: list of {label: (frames, bits, payload_bits, pct)}."""
    blocks, cur = [], {}
    with open(path) as f:
        for line in f:
            m = CBL_LINE.match(line)
            if m:
                label = f"{m.group(1)}@{m.group(2)}"
                if label in cur:  # the same label twice in a block: a second one of that name
                    label += "#2"
                cur[label] = tuple(int(m.group(k)) for k in range(3, 7))
            elif not line.strip() and cur:
                blocks.append(cur)
                cur = {}
    if cur:
        blocks.append(cur)
    return blocks


def analyze_canbusload(d, meta, traffic, scale, bitrate):
    path = os.path.join(d, "canbusload.txt")
    if not os.path.isfile(path):
        return None
    with open(os.path.join(d, "canbusload.cmd")) as f:
        cmd = f.read().strip()
    blocks = read_canbusload(path)
    labels = []
    for b in blocks:
        for k in b:
            if k not in labels:
                labels.append(k)
    per = {}
    for label in labels:
        rate = int(label.split("@")[1].split("#")[0])
        rows = [b.get(label, (0, 0, 0, 0)) for b in blocks]
        nz = [i for i, r in enumerate(rows) if r[0] > 0]
        full = nz[1:-1] if len(nz) > 2 else []
        per[label] = {
            "rate_arg": rate,
            "intervals": len(rows),
            "frames": sum(r[0] for r in rows),
            "bits": sum(r[1] for r in rows),
            "pct_per_interval": [r[3] for r in rows],
            "full_intervals": len(full),
            # Its own figure, bits * 100 / rate, per (wall) second, over the full intervals.
            "pct_full_median": (sorted(rows[i][3] for i in full)[len(full) // 2] if full else None),
            # The same before its integer truncation, as a fraction of the bus.
            "load_full_mean": (rnd(sum(rows[i][1] for i in full) / len(full) / rate) if full else None),
        }
    # The witness over the same frames: everything on vcan1 after canbusload opened its sockets
    # is the shared traffic (it started after the Start).
    wit_bits = sum(x["bits"] for x in traffic)
    return {"command": cmd, "output": os.path.relpath(path, os.path.dirname(os.path.dirname(d))),
            "blocks": len(blocks), "per_label": per, "witness_frames": len(traffic),
            "witness_bits": wit_bits}


def analyze_phase(d, max_error, limit):
    notes = []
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
    try:
        bitrate = int(meta["bitrate"])
        scale = float(meta["time_scale"])
        ids = [int(x, 16) for x in meta["ids"]]
    except (KeyError, ValueError, TypeError) as e:
        raise BadInput(f"{meta_path}: bad bitrate/time_scale/ids ({e})")
    if bitrate <= 0 or scale <= 0:
        raise BadInput(f"{meta_path}: bitrate and time_scale must be positive")
    frames, dropped = gl.read_frames(frames_path)
    src, dst = meta.get("src", "vcan0"), meta.get("dst", "vcan1")
    a = sorted(frames.get(src, []), key=lambda x: x[0])
    b = frames.get(dst, [])
    starts = [t for t, i, _ in a if i == RIG_CONTROL_ID]
    if not starts:
        raise BadInput(f"{d}: no RigControl frame on {src}: the Start was not sent")
    t_start = starts[0]
    gw = read_gateway(d, notes)

    # The vcan1 copies, by (id, payload); the first of each.
    got, dup_b = {}, 0
    b_index = {}
    for k, (t, i, data) in enumerate(b):
        key = (i, data)
        if key in got:
            dup_b += 1
            continue
        got[key] = t
        b_index[key] = k
    # What the gateway was offered: every vcan0 frame from the Start on (the Start included).
    seen, dup_a, offers, recs, other = set(), 0, [], [], 0
    for t, i, data in a:
        if t < t_start:
            continue
        key = (i, data)
        if key in seen:
            dup_a += 1
            continue
        seen.add(key)
        if i not in ids and i != RIG_CONTROL_ID:
            other += 1
        bits = frame_bits(i, data)
        offers.append(((t - t_start) * 1e-9 * scale, 0, i, bits))
        recs.append({"id": i, "data": data, "t0": t, "t1": got.get(key), "bits": bits,
                     "traffic": i in ids})
    sched = schedule(offers, bitrate, limit)
    bt = 1.0 / bitrate
    # Drops: the model's (predicted) against the frames missing on vcan1.
    drop_ok = drop_delivered = lost = 0
    lost_ids = {}
    kept = []
    for r, o, sc in zip(recs, offers, sched):
        if sc is None:
            if r["t1"] is None:
                drop_ok += 1
            else:
                drop_delivered += 1
            continue
        if r["t1"] is None:
            lost += 1
            lost_ids[f"{r['id']:x}"] = lost_ids.get(f"{r['id']:x}", 0) + 1
            continue
        start, at = sc
        r["offer"] = o[0]
        r["start"] = start
        r["at"] = at
        r["pred"] = at - o[0]
        r["iso"] = (r["bits"] - 3) * bt
        r["meas"] = (r["t1"] - r["t0"]) * 1e-9 * scale
        r["deliv_meas"] = (r["t1"] - t_start) * 1e-9 * scale
        kept.append(r)
    recs = kept
    if not recs:
        raise BadInput(f"{d}: nothing was forwarded")
    traffic = [r for r in recs if r["traffic"]]
    if not traffic:
        raise BadInput(f"{d}: no frame of ids {meta['ids']} was forwarded")
    # Order on vcan1 against vcan0 (one FIFO: the model keeps it).
    idx = [b_index[(r["id"], r["data"])] for r in recs]
    inversions = sum(1 for x, y in zip(idx, idx[1:]) if y < x)
    queued = sum(1 for r in traffic if r["pred"] > r["iso"] + 1e-12)

    us = 1e6
    meas = [r["meas"] for r in traffic]
    pred = [r["pred"] for r in traffic]
    iso = [r["iso"] for r in traffic]
    err = [(r["meas"] - r["pred"]) / r["pred"] for r in traffic]
    abs_err = [abs(e) for e in err]
    resid_wall = [(r["meas"] - r["pred"]) / scale for r in traffic]  # wall s the gateway added
    m50 = gl.quantile(sorted(meas), 0.5)
    p50 = gl.quantile(sorted(pred), 0.5)
    i50 = gl.quantile(sorted(iso), 0.5)
    p50_error = rel(m50, p50)
    wire = gw.get("wire") or {}
    late = gw.get("wire_late_us") or {}

    # Bus load.
    bits_b = 0
    n_b = 0
    start_data = next(data for t, i, data in a if t == t_start and i == RIG_CONTROL_ID)
    start_b = got.get((RIG_CONTROL_ID, start_data))
    for t, i, data in b:
        if start_b is not None and t < start_b:
            continue
        bits_b += frame_bits(i, data)
        n_b += 1
    busy_rec = bits_b / bitrate
    span = wire.get("span_s") or 0.0
    busy_model = (wire.get("load") or 0.0) * span
    first_offer = min(r["offer"] for r in traffic)
    last_meas = max(r["deliv_meas"] for r in traffic)
    last_pred = max(r["at"] for r in traffic)
    tbits = sum(r["bits"] for r in traffic)
    load = {
        "model_load": rnd(wire.get("load"), 5),
        "model_span_s": rnd(span, 4),
        "model_frames": wire.get("frames"),
        "model_busy_s": rnd(busy_model, 6),
        "recorded_frames_on_dst": n_b,
        "recorded_bits_on_dst": bits_b,
        "recorded_busy_s": rnd(busy_rec, 6),
        "recorded_load_over_model_span": rnd(busy_rec / span, 5) if span > 0 else None,
        "load_error_over_model_span": rnd(rel(busy_rec / span, wire.get("load")), 5)
        if span > 0 else None,
        # While the traffic ran: from its first offer to its last delivery, run clock.
        "traffic_bits": tbits,
        "traffic_window_measured_s": rnd(last_meas - first_offer, 5),
        "traffic_window_predicted_s": rnd(last_pred - first_offer, 5),
        "traffic_load_measured": rnd(tbits * bt / (last_meas - first_offer), 4)
        if last_meas > first_offer else None,
        "traffic_load_predicted": rnd(tbits * bt / (last_pred - first_offer), 4)
        if last_pred > first_offer else None,
    }
    if wire.get("frames") is not None and wire["frames"] != n_b:
        notes.append(f"the model delivered {wire['frames']} frames, {n_b} were recorded on {dst}")
    cbl = analyze_canbusload(d, meta, traffic, scale, bitrate)

    # Where the error comes from: the wall time the gateway added to each frame beyond the
    # model's delay, against how late (or early) it sent what its model delivered.
    early = gw.get("wire_early_us") or {}
    r50 = gl.quantile(sorted(resid_wall), 0.5) * us
    late50 = late.get("p50")
    attribution = {
        "residual_wall_us": qstats(resid_wall, us, 1),
        "wire_late_wall_us": late,
        "wire_early_wall_us": early,
        "wire_lead_wall_us": gw.get("wire_lead_us"),
        "residual_sim_us_p50": rnd(r50 * scale, 2),
        "residual_pct_of_pred_p50": rnd(r50 * scale / (p50 * us) * 100, 2),
        "late_pct_of_pred_p50": rnd(late50 * scale / (p50 * us) * 100, 2)
        if late50 is not None else None,
    }
    if dup_a or dup_b:
        notes.append(f"duplicate (id, payload): {dup_a} on {src}, {dup_b} on {dst}")
    if any(dropped.values()):
        notes.append(f"kernel drops on the recorder's sockets: {dropped}")
    if lost:
        notes.append(f"{lost} frames the model delivers never reached {dst} ({lost_ids})")
    if drop_delivered:
        notes.append(f"{drop_delivered} frames the model drops (queue limit {limit}) reached {dst}")
    gw_dropped = (gw.get("wire") or {}).get("dropped")
    if gw_dropped is not None and gw_dropped != drop_ok + drop_delivered:
        notes.append(f"the gateway's model dropped {gw_dropped} frames, the offline model "
                     f"{drop_ok + drop_delivered}")
    if other:
        notes.append(f"{other} frames of other ids forwarded (in the model and the load)")
    if inversions:
        notes.append(f"{inversions} order inversions on {dst} against {src}")
    bits_t = [r["bits"] for r in traffic]
    by_id = {}
    for i in sorted({r["id"] for r in traffic}):
        rs = [r for r in traffic if r["id"] == i]
        mi = gl.quantile(sorted(r["meas"] for r in rs), 0.5)
        pi = gl.quantile(sorted(r["pred"] for r in rs), 0.5)
        by_id[f"{i:x}"] = {"frames": len(rs), "measured_p50_us": rnd(mi * us, 2),
                           "predicted_p50_us": rnd(pi * us, 2), "p50_error": rnd(rel(mi, pi), 4),
                           "rel_error_per_frame_p50": rnd(gl.quantile(sorted(
                               (r["meas"] - r["pred"]) / r["pred"] for r in rs), 0.5), 4)}
    # The check: the phase's p50 error and, with several ids (lengths), each id's.
    errs = [p50_error] + ([v["p50_error"] for v in by_id.values()] if len(by_id) > 1 else [])
    worst = max(errs, key=lambda e: -1 if e is None else abs(e))
    ok = all(e is not None and abs(e) <= max_error for e in errs)
    check = {"p50_error": rnd(p50_error, 4), "worst_p50_error": rnd(worst, 4),
             "max_error": max_error, "ok": ok}
    return {
        "phase": os.path.basename(d),
        "name": meta.get("phase"),
        "gateway_command": meta.get("gateway"),
        "cangen": meta.get("cangen"),
        "bitrate": bitrate,
        "time_scale": scale,
        "wall_s": meta.get("wall_s"),
        "queue_limit": limit,
        "frames": {"sent_after_start": len(seen) - 1, "measured": len(traffic), "lost": lost,
                   "predicted_dropped": drop_ok + drop_delivered, "dropped_and_missing": drop_ok,
                   "dropped_but_delivered": drop_delivered,
                   "gateway_dropped": (gw.get("wire") or {}).get("dropped"),
                   "queued_in_prediction": queued, "order_inversions": inversions,
                   "bits_min": min(bits_t), "bits_max": max(bits_t),
                   "bits_mean": rnd(sum(bits_t) / len(bits_t), 2)},
        "delay_sim_us": {
            "measured": qstats(meas, us),
            "predicted": qstats(pred, us),
            "isolated_formula": qstats(iso, us),
        },
        "p50_error": rnd(p50_error, 4),
        "p50_error_vs_isolated_formula": rnd(rel(m50, i50), 4),
        "by_id": by_id,
        "rel_error_per_frame": qstats(err, 1.0, 4),
        "abs_rel_error_per_frame": qstats(abs_err, 1.0, 4),
        "gateway": {
            "wire": wire,
            "wire_late_us": late,
            "wire_early_us": early,
            "wire_lead_us": gw.get("wire_lead_us"),
            "wire_p50_vs_predicted_p50": rnd(rel(wire.get("p50_us"), p50 * us), 4),
            "to_controller": gw.get("to_controller"),
            "send_errors": gw.get("send_errors"),
            "t_end": gw.get("t_end"),
            "stderr": _lines(os.path.join(d, "gateway.stderr")),
        },
        "attribution": attribution,
        "load": load,
        "canbusload": cbl,
        "check": check,
        "notes": notes,
    }


def _lines(p):
    if not os.path.isfile(p):
        return None
    with open(p) as f:
        return [l.rstrip("\n") for l in f if l.strip()]


# --- the report ---------------------------------------------------------------------------

def analyze(args):
    raw = args.raw
    if not os.path.isdir(raw):
        raise BadInput(f"no folder {raw}")
    dirs = sorted(os.path.join(raw, n) for n in os.listdir(raw)
                  if os.path.isdir(os.path.join(raw, n)))
    if not dirs:
        raise BadInput(f"no phases under {raw}")
    env = {}
    for name in ("env.json", "host.json"):
        p = os.path.join(raw, name)
        if os.path.isfile(p):
            with open(p) as f:
                env.update(json.load(f))
    limit = args.queue_limit if args.queue_limit > 0 else None
    phases = [analyze_phase(d, args.max_error, limit) for d in dirs]
    problems = [f"{p['phase']}: {n}" for p in phases for n in p["notes"]]
    report = {
        "benchmark": "rig gateway's wire model: measured per-frame delay and bus load against "
                     "the model's prediction",
        "method": "kernel receive stamps (SO_TIMESTAMPNS) of each frame on vcan0 and vcan1; "
                  "measured delay = (vcan1 stamp - vcan0 stamp) * time_scale (run-clock "
                  "seconds); predicted = the wire model run offline on the vcan0 stamps "
                  "(offer = (stamp - Start's stamp) * time_scale), bits from "
                  "scripts/witness/can_bits.py; p50 error = (measured p50 - predicted p50) / "
                  "predicted p50",
        "env": env,
        "max_error": args.max_error,
        "queue_limit": limit,
        "phases": phases,
        "problems": problems,
        "ok": all(p["check"]["ok"] for p in phases),
    }
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "report.json"), "w") as f:
        json.dump(report, f, indent=2)
        f.write("\n")
    md = summary_md(report)
    with open(os.path.join(args.out, "summary.md"), "w") as f:
        f.write(md)
    sys.stdout.write(md)
    return 0 if report["ok"] else EXIT_ABOVE


def fmt(v, nd=None, unit=""):
    if v is None:
        return "–"
    if nd is not None:
        return f"{v:.{nd}f}{unit}"
    return f"{v:g}{unit}"


def pct(v, nd=1):
    return "–" if v is None else f"{v * 100:+.{nd}f} %"


def summary_md(rep):
    env = rep["env"]
    pre = env.get("preempt", "?")
    if "(" in pre and ")" in pre:
        pre = pre[pre.index("(") + 1:pre.index(")")]
    lines = ["# Wire model: measured against predicted, vcan0 → rig gateway → vcan1", ""]
    lines.append(f"Environment: {env.get('where', '?')}; kernel {env.get('kernel', '?')}; "
                 f"preemption {pre}; clocksource {env.get('clocksource', '?')}. Bus "
                 f"{env.get('bitrate', '?')} bit/s, time scale {env.get('time_scale', '?')} "
                 f"(simulated s per wall s); gateway SCHED_FIFO "
                 f"{env.get('gateway_rt_priority', '?') or 'off (SCHED_OTHER)'}; rig "
                 f"`{env.get('rig', '?')}` built from {str(env.get('rig_commit', '?'))[:10]}"
                 f"{' (work tree with changes)' if env.get('rig_tree_changed_files') else ''}.")
    if "host_loadavg_before" in env:
        lines.append("")
        lines.append(f"Host: {env.get('host_cpus', '?')} CPUs, load average (1, 5, 15 min) "
                     f"{env['host_loadavg_before']} before, {env.get('host_loadavg_after', '?')} "
                     f"after (the VM's vCPU is one host thread: other work on the host stalls it).")
    lines.append("")
    lines.append("Per-frame delay on the run clock (simulated µs): measured = (vcan1 stamp − "
                 "vcan0 stamp) × time scale; predicted = the model run offline on the vcan0 "
                 "stamps, bits from the Python witness. p50 error = (measured p50 − predicted "
                 "p50) / predicted p50.")
    lines.append("")
    lines.append("| phase | frames | dropped: model / gateway (missing) | lost | bits | queued | "
                 "measured p50 / p99 | predicted p50 / p99 | p50 error | per-frame error p50 / p99 "
                 "| gateway `wire` p50 / p99 |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|---|")
    for p in rep["phases"]:
        fr, ds = p["frames"], p["delay_sim_us"]
        m, pr = ds["measured"], ds["predicted"]
        e = p["rel_error_per_frame"]
        w = p["gateway"]["wire"]
        lines.append(
            f"| {p['name']} | {fr['measured']} | {fr['predicted_dropped']} / "
            f"{fmt(fr['gateway_dropped'])} ({fr['dropped_and_missing']}) | {fr['lost']} | "
            f"{fr['bits_min']}–{fr['bits_max']} | "
            f"{fr['queued_in_prediction']} | {fmt(m['p50'], 1)} / {fmt(m['p99'], 1)} | "
            f"{fmt(pr['p50'], 1)} / {fmt(pr['p99'], 1)} | **{pct(p['p50_error'])}** | "
            f"{pct(e['p50'])} / {pct(e['p99'])} | {fmt(w.get('p50_us'), 0)} / {fmt(w.get('p99_us'), 0)} |")
    lines.append("")
    lines.append(f"Frames: traffic frames delivered and compared; dropped: by the offline model "
                 f"(sender queue limit {rep.get('queue_limit') or 'none'}, from "
                 f"{rep['env'].get('queue_limit_source', 'the option')}) / by the gateway's "
                 f"model (`wire.dropped`), and how many of them are indeed missing on vcan1; "
                 f"lost: frames the model delivers that never reached vcan1; queued: compared "
                 f"frames that waited for the bus in the prediction. Delays in simulated µs.")
    multi = [p for p in rep["phases"] if len(p["by_id"]) > 1]
    for p in multi:
        lines.append(f"By id in the {p['name']} phase (its delays are a mixture of frame lengths, "
                     f"so the p50 of the whole can fall between the clusters): " + "; ".join(
                         f"{k}: {v['frames']} frames, measured p50 {fmt(v['measured_p50_us'], 1)}, "
                         f"predicted {fmt(v['predicted_p50_us'], 1)} µs, p50 error "
                         f"{pct(v['p50_error'])}, per-frame error p50 {pct(v['rel_error_per_frame_p50'])}"
                         for k, v in p["by_id"].items()) + ".")
        lines.append("")
    lines.append("Traffic: " + "; ".join(f"{p['name']}: `{p['cangen']}`" for p in rep["phases"]) + ".")
    lines.append("")
    lines.append("Where the difference comes from: per frame, the wall time the gateway added "
                 "beyond the model's delay, (measured − predicted) / time scale, beside its own "
                 "account of how late (`wire_late_us`) or early (`wire_early_us`, sent ahead by "
                 "its measured wake-up latency, `wire_lead_us`) it sent what its model "
                 "delivered, wall µs; what is left is the send itself up to the vcan1 stamp and, "
                 "for a gateway that offers a frame at its read rather than its stamp, the read "
                 "delay:")
    lines.append("")
    lines.append("| phase | added p50 / p99 (wall µs) | late: frames, p50 / p99 | early: frames, p50 / p99 | lead | added p50 on the run clock | as % of predicted p50 |")
    lines.append("|---|---|---|---|---|---|---|")
    for p in rep["phases"]:
        at = p["attribution"]
        rw = at["residual_wall_us"]
        lt, ea = at["wire_late_wall_us"], at["wire_early_wall_us"]
        lines.append(f"| {p['name']} | {fmt(rw['p50'])} / {fmt(rw['p99'])} | "
                     f"{fmt(lt.get('count'))}, {fmt(lt.get('p50'))} / {fmt(lt.get('p99'))} | "
                     f"{fmt(ea.get('count'))}, {fmt(ea.get('p50'))} / {fmt(ea.get('p99'))} | "
                     f"{fmt(at['wire_lead_wall_us'], 1)} | "
                     f"{fmt(at['residual_sim_us_p50'])} µs | {fmt(at['residual_pct_of_pred_p50'])} % |")
    lines.append("")
    lines.append("Bus load. The model's `wire.load` is its busy time over its whole run "
                 "(`span_s`, from the Start to the gateway's end, idle time included); the "
                 "recorded one is Σ witness bits of the frames recorded on vcan1 / bitrate over "
                 "that same span; the traffic load is over the traffic's own window (first offer "
                 "to last delivery), measured and predicted:")
    lines.append("")
    lines.append("| phase | model frames / busy s / span s / load | recorded frames / busy s / load | error | traffic load measured / predicted |")
    lines.append("|---|---|---|---|---|")
    for p in rep["phases"]:
        l = p["load"]
        lines.append(f"| {p['name']} | {l['model_frames']} / {fmt(l['model_busy_s'])} / "
                     f"{fmt(l['model_span_s'])} / {fmt(l['model_load'])} | "
                     f"{l['recorded_frames_on_dst']} / {fmt(l['recorded_busy_s'])} / "
                     f"{fmt(l['recorded_load_over_model_span'])} | {pct(l['load_error_over_model_span'], 3)} | "
                     f"{fmt(l['traffic_load_measured'])} / {fmt(l['traffic_load_predicted'])} |")
    for p in rep["phases"]:
        c = p.get("canbusload")
        if not c:
            continue
        lines.append("")
        lines.append(f"canbusload during the {p['name']} phase: `{c['command']}` ({c['blocks']} "
                     f"one-second intervals, wall clock). Its percentage is bits × 100 / the "
                     f"bitrate given, per wall second; at time scale {p['time_scale']:g} a wall "
                     f"second holds {p['time_scale']:g} s of run time, so the run clock's load "
                     f"reads at bitrate × scale = {int(round(p['bitrate'] * p['time_scale']))}:")
        lines.append("")
        lines.append("| interface@rate | frames | bits (exact) | full intervals | its % (median, full intervals) | load (mean, full intervals) |")
        lines.append("|---|---|---|---|---|---|")
        for label, s in c["per_label"].items():
            lines.append(f"| {label.replace('#2', ' (2nd)')} | {s['frames']} | {s['bits']} | {s['full_intervals']} | "
                         f"{fmt(s['pct_full_median'])} % | {fmt(s['load_full_mean'])} |")
        lines.append("")
        lines.append(f"The witness counts {c['witness_bits']} bits over the {c['witness_frames']} "
                     f"traffic frames recorded on vcan1; the traffic load over the traffic's "
                     f"window, measured {fmt(p['load']['traffic_load_measured'])}, predicted "
                     f"{fmt(p['load']['traffic_load_predicted'])}. Per interval "
                     f"(%): " + "; ".join(f"{k}: {' '.join(str(x) for x in s['pct_per_interval'])}"
                                           for k, s in c["per_label"].items()))
    lines.append("")
    for p in rep["phases"]:
        c = p["check"]
        verdict = "ok" if c["ok"] else "ABOVE THE LIMIT"
        per_id = (f", worst of its ids {pct(c['worst_p50_error'])}" if len(p["by_id"]) > 1 else "")
        lines.append(f"- {p['name']}: p50 error {pct(c['p50_error'])}{per_id} "
                     f"(limit ±{c['max_error'] * 100:g} %): {verdict}")
    if rep["problems"]:
        lines.append("")
        lines.append("Problems:")
        lines.extend(f"- {x}" for x in rep["problems"])
    lines.append("")
    return "\n".join(lines)


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("analyze")
    a.add_argument("--raw", required=True)
    a.add_argument("--out", required=True)
    a.add_argument("--max-error", type=float, default=0.10)
    a.add_argument("--queue-limit", type=int, default=10,
                   help="frames a sender's queue holds waiting in the model (rig/src/experiment/wire.rs "
                        "NODE_QUEUE); 0: unbounded (rig versions before a6880eb)")
    sub.add_parser("selftest")
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:
        return EXIT_BAD_INPUT if e.code else 0
    try:
        if args.cmd == "selftest":
            return selftest()
        return analyze(args)
    except BadInput as e:
        print(f"wire_model.py: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
