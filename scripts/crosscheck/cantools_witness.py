#!/usr/bin/env python3
"""cantools as an independent witness of the rig's message set.

    cantools_witness.py decode LOG          candump log -> one JSON object per frame
    cantools_witness.py encode MESSAGE JSON  physical values -> frame as cansend's ID#HEX

Decoding uses only the DBC (protocol/ifoc.dbc) through cantools. Encoding also fills the
message's alive counter (from the JSON, default 0) and its CRC-8 (SAE J1850: polynomial 0x1D,
initial value 0xFF, final XOR 0xFF) over the 16-bit message id, little-endian, followed by payload
bytes 0..6 -- computed here, independently of the rig.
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
            print(json.dumps({"id": fid, "message": msg.name, "values": {k: float(v) for k, v in values.items()}}))
    elif sys.argv[1] == "encode":
        msg = db.get_message_by_name(sys.argv[2])
        values = json.loads(sys.argv[3])
        counter, crc = E2E[msg.name]
        values.setdefault(counter, 0)
        values[crc] = 0
        data = bytearray(msg.encode(values, strict=True))
        data[7] = crc8_j1850(bytes([msg.frame_id & 0xFF, msg.frame_id >> 8]) + bytes(data[:7]))
        print(f"{msg.frame_id:03X}#{data.hex().upper()}")
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main()
