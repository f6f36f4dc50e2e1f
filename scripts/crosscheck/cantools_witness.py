#!/usr/bin/env python3
"""cantools as an independent witness of the rig's message set.

    cantools_witness.py decode LOG [RUN_ID]          candump log -> one JSON object per frame
    cantools_witness.py encode MESSAGE JSON [RUN_ID]  physical values -> frame as cansend's ID#HEX

Decoding uses only the DBC (protocol/ifoc.dbc) through cantools; with RUN_ID each object also
says whether the frame's CRC is that of run identity RUN_ID ("crc_ok"). Encoding also fills the
message's alive counter (from the JSON, default 0) and its CRC-8 (SAE J1850: polynomial 0x1D,
initial value 0xFF, final XOR 0xFF) over the data id -- the 16-bit message id, little-endian,
then the 32-bit run identity RUN_ID (default 0, the tools' unbound identity), little-endian --
followed by payload bytes 0..6: computed here, independently of the rig.
"""
import json
import os
import re
import sys

import cantools

DBC = os.path.join(os.path.dirname(__file__), "..", "..", "protocol", "ifoc.dbc")
E2E = {
    "CurrentCommand": ("CmdCounter", "CmdCrc"),
    "SpeedFeedback": ("FbCounter", "FbCrc"),
    "ControllerStatus": ("CsCounter", "CsCrc"),
    "PlantStatus": ("PsCounter", "PsCrc"),
    "RigControl": ("RcCounter", "RcCrc"),
}


def crc8_j1850(data):
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def e2e_crc(frame_id, run_id, data):
    data_id = frame_id.to_bytes(2, "little") + run_id.to_bytes(4, "little")
    return crc8_j1850(data_id + bytes(data[:7]))


def run_arg(i):
    return int(sys.argv[i], 0) if len(sys.argv) > i else None


def main():
    db = cantools.database.load_file(DBC)
    if sys.argv[1] == "decode":
        pat = re.compile(r"^\((\d+)\.(\d+)\)\s+(\S+)\s+([0-9A-Fa-f]{3})#([0-9A-Fa-f]*)\s*$")
        for line in open(sys.argv[2]):
            m = pat.match(line)
            if not m:
                continue
            fid, data = int(m.group(4), 16), bytes.fromhex(m.group(5))
            msg = db.get_message_by_frame_id(fid)
            values = msg.decode(data, decode_choices=False)
            out = {"id": fid, "message": msg.name, "values": {k: float(v) for k, v in values.items()}}
            run_id = run_arg(3)
            if run_id is not None:
                out["crc_ok"] = len(data) == 8 and data[7] == e2e_crc(fid, run_id, data)
            print(json.dumps(out))
    elif sys.argv[1] == "encode":
        msg = db.get_message_by_name(sys.argv[2])
        values = json.loads(sys.argv[3])
        counter, crc = E2E[msg.name]
        values.setdefault(counter, 0)
        values[crc] = 0
        data = bytearray(msg.encode(values, strict=True))
        data[7] = e2e_crc(msg.frame_id, run_arg(4) or 0, data)
        print(f"{msg.frame_id:03X}#{data.hex().upper()}")
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main()
