#!/usr/bin/env python3
"""The MCAP libraries of its own format as an independent reader of the rig's recordings.

    mcap_witness.py RUN_DIR   reads RUN_DIR/telemetry.mcap and RUN_DIR/trace.csv

Decodes every message of telemetry.mcap with `mcap` and `mcap-ros2-support` (the `ros2msg`
schemas written in the file, CDR messages), and checks, independently of the rig's own code:
each topic's `seq` runs 0, 1, 2, ... without a gap; each message's publish time is its run time
`t` in ns and its log time the same instant on the bus's clock, epoch + t * wall_per_sim_s (the
run's time base, from RUN_DIR/report.json's `extra.time_base`; simulated time itself, epoch 0,
when the report has none); and every row of trace.csv (which the rig derives from the same
samples) equals the decoded plant sample of the same `t`, field by field, exactly.

With RUN_DIR/bus.log present it also checks that the bus log is on the same clock: each
SpeedFeedback frame, decoded by cantools from protocol/ifoc.dbc, carries the plant's time
(PlantTime, 0.1 ms steps); its stamp, taken back to run time through the same time base, must
not be before it, nor later than `--max-lag` seconds of run time (default 0.002: the frame of
an in-process run is stamped at the step it is sent in).

Prints one JSON object with the counts; exit status 1 on any mismatch.
"""
import argparse
import csv
import json
import os
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

# trace.csv column -> the plant sample's field.
PLANT_COLUMNS = {
    "x1_wb": "x1",
    "x2_wb": "x2",
    "w_rad_s": "w",
    "u1_rad_s": "u1",
    "u2_a": "u2",
    "u3_a": "u3",
    "t_m_nm": "t_m",
    "t_e_nm": "t_e",
}


def time_base(run_dir):
    """(epoch ns, wall seconds per simulated second) from the run's report, simulated time
    when it names none."""
    try:
        with open(os.path.join(run_dir, "report.json")) as f:
            report = json.load(f)
    except FileNotFoundError:
        return 0, 1.0
    tb = (report.get("extra") or {}).get("time_base")
    if not tb:
        return 0, 1.0
    return int(tb["epoch_unix_ns"]), float(tb["wall_per_sim_s"])


def check_bus_log(run_dir, epoch_ns, k, max_lag, problems):
    """Frames checked, and the largest lag (s of run time) of a feedback frame's stamp after
    the plant time it carries."""
    import can
    import cantools

    here = os.path.dirname(os.path.abspath(__file__))
    db = cantools.database.load_file(os.path.join(here, "..", "..", "protocol", "ifoc.dbc"))
    fb = db.get_message_by_name("SpeedFeedback")
    checked, worst = 0, None
    with can.CanutilsLogReader(os.path.join(run_dir, "bus.log")) as reader:
        for m in reader:
            if m.arbitration_id != fb.frame_id or m.is_error_frame:
                continue
            plant_t = fb.decode(bytes(m.data), decode_choices=False)["PlantTime"]
            stamp_ns = round(m.timestamp * 1e9)
            t = (stamp_ns - epoch_ns) / 1e9 / k
            lag = t - plant_t
            checked += 1
            worst = lag if worst is None else max(worst, lag)
            if (lag < -1e-6 or lag > max_lag) and len(problems) < 10:
                problems.append(f"bus.log: feedback of plant time {plant_t} stamped at run time {t}")
    return checked, worst


def main(run_dir, max_lag):
    problems = []
    counts = {}
    epoch_ns, k = time_base(run_dir)
    schemas = {}
    plant_by_t = {}
    with open(os.path.join(run_dir, "telemetry.mcap"), "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages():
            topic = channel.topic
            n = counts.get(topic, 0)
            if msg.seq != n and len(problems) < 10:
                problems.append(f"{topic}: seq {msg.seq} where {n} was due")
            counts[topic] = n + 1
            schemas[topic] = [schema.name, schema.encoding, channel.message_encoding]
            t_ns = round(msg.t * 1e9) if msg.t > 0 else 0
            if abs(message.publish_time - t_ns) > 1 and len(problems) < 10:
                problems.append(f"{topic} seq {msg.seq}: publish time {message.publish_time} for t {msg.t}")
            log_ns = epoch_ns + (round(msg.t * k * 1e9) if msg.t > 0 else 0)
            if abs(message.log_time - log_ns) > 1 and len(problems) < 10:
                problems.append(f"{topic} seq {msg.seq}: log time {message.log_time} for t {msg.t}, {log_ns} due")
            if topic == "/plant":
                plant_by_t[msg.t] = msg
    rows = 0
    with open(os.path.join(run_dir, "trace.csv"), newline="") as f:
        for row in csv.DictReader(f):
            rows += 1
            t = float(row["t_s"])
            p = plant_by_t.get(t)
            if p is None:
                problems.append(f"trace row at t = {t}: no plant message")
                continue
            for col, field in PLANT_COLUMNS.items():
                if float(row[col]) != getattr(p, field):
                    problems.append(f"t = {t}: {col} {row[col]} in the trace, {getattr(p, field)!r} in the MCAP")
            if len(problems) >= 10:
                break
    bus = None
    if os.path.exists(os.path.join(run_dir, "bus.log")):
        checked, worst = check_bus_log(run_dir, epoch_ns, k, max_lag, problems)
        if checked == 0:
            problems.append("bus.log holds no SpeedFeedback frame")
        bus = {"feedback_checked": checked, "worst_lag_s": worst}
    print(json.dumps({
        "messages": counts,
        "schemas": schemas,
        "rows_checked": rows,
        "time_base": {"epoch_unix_ns": epoch_ns, "wall_per_sim_s": k},
        "bus_log": bus,
        "problems": problems,
    }))
    return 1 if problems else 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir")
    ap.add_argument("--max-lag", type=float, default=0.002)
    a = ap.parse_args()
    sys.exit(main(a.run_dir, a.max_lag))
