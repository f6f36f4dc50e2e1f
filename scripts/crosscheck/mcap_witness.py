#!/usr/bin/env python3
"""The MCAP libraries of its own format as an independent reader of the rig's recordings.

    mcap_witness.py RUN_DIR   reads RUN_DIR/telemetry.mcap and RUN_DIR/trace.csv

Decodes every message of telemetry.mcap with `mcap` and `mcap-ros2-support` (the `ros2msg`
schemas written in the file, CDR messages), and checks, independently of the rig's own code:
each topic's `seq` runs 0, 1, 2, ... without a gap; each message's log time is its simulated
time `t` in ns; and every row of trace.csv (which the rig derives from the same samples) equals
the decoded plant sample of the same `t`, field by field, exactly. Prints one JSON object with
the counts; exit status 1 on any mismatch.
"""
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


def main(run_dir):
    problems = []
    counts = {}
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
            if message.log_time != (round(msg.t * 1e9) if msg.t > 0 else 0) and len(problems) < 10:
                problems.append(f"{topic} seq {msg.seq}: log time {message.log_time} for t {msg.t}")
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
    print(json.dumps({"messages": counts, "schemas": schemas, "rows_checked": rows, "problems": problems}))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
