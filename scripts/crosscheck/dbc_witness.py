#!/usr/bin/env python3
"""cantools as an independent witness of the rig's generic DBC codec (protocol/src/dbc.rs).

    dbc_witness.py DBC < REQUESTS > ANSWERS

One JSON request per line, one JSON answer per line, in order:

    {"decode": {"id": 291, "extended": false, "data": "0011..."}}
        -> {"name": "InvCommand", "signals": {"Torque": -1.5, ...}, "labels": {"State": "Ready"}}
    {"encode": {"name": "InvCommand", "signals": {"Torque": -1.5, ...}}}
        -> {"data": "0011..."}

Decoding gives the physical values of the signals present (a multiplexed message: those of its
switch value), and the value-table labels of those that have one. Encoding starts from all-zero
bytes, as the rig does. Only the DBC, through cantools, decides.
"""
import json
import sys

import cantools


def main():
    db = cantools.database.load_file(sys.argv[1], strict=True)
    for line in sys.stdin:
        req = json.loads(line)
        if "decode" in req:
            d = req["decode"]
            msg = next(
                m
                for m in db.messages
                if m.frame_id == d["id"] and bool(m.is_extended_frame) == d["extended"]
            )
            data = bytes.fromhex(d["data"])
            raw = msg.decode(data, decode_choices=False, scaling=False)
            phys = msg.decode(data, decode_choices=False, scaling=True)
            labels = {}
            for name, value in raw.items():
                sig = msg.get_signal_by_name(name)
                if sig.choices and int(value) in sig.choices:
                    labels[name] = str(sig.choices[int(value)])
            out = {
                "name": msg.name,
                "signals": {k: float(v) for k, v in phys.items()},
                "labels": labels,
            }
        else:
            e = req["encode"]
            msg = db.get_message_by_name(e["name"])
            data = msg.encode(e["signals"], scaling=True, padding=False, strict=False)
            out = {"data": data.hex()}
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
