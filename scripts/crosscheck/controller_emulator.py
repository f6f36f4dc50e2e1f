#!/usr/bin/env python3
"""A drive controller under test on a CAN bus (an ECU running IFOC), speaking
profiles/example_ecu.dbc.

Built on python-can and cantools only, with numpy and scipy for its starting point: the law
(4)-(6) of Bazanella & Reginatto (2000) with the PI speed loop, its own estimate of the inverse
rotor time constant c1_hat = kappa c1 and its gains from a scenario file. It shares no code
with the rig: the device's protocol is written here from its DBC and its documentation below.

Protocol (what the device does):
  - ECU_CurrentRef every --period seconds of wall time: slip frequency, flux and torque current
    references, ECU_Run (Run while it controls, Stop otherwise), the 4-bit ECU_RefCounter
    stepping by one per frame, ECU_RefCrc the CRC-8 SAE J1850 over the data id 0x3C and bytes
    0..6. Before the first speed it sends Stop with zero references.
  - ECU_Feedback from the inverter: accepted only with a valid checksum (XOR of bytes 0..6) and
    a counter that moved on. The first accepted speed starts its control, its clock (the
    scenario's time: speed reference and kappa) and its PI loop, which starts at the operating
    point of t = 0 (u3 = ki I0), found with scipy's brentq as the inverter emulator does.
  - No valid speed for --feedback-timeout seconds while controlling: Stop with zero references,
    latched (its safe state).

    controller_emulator.py --bus vcan0 --dbc profiles/example_ecu.dbc --scenario S.toml
        [--period 0.001] [--time-scale 1.0] [--duration 10] [--feedback-timeout 0.05]
        [--silent-after S] [--iq-step-at S --iq-step A]

--time-scale is the scenario's simulated seconds per wall second (the rig's --time-scale); the
PI loop integrates over --period x --time-scale simulated seconds per frame. --silent-after: it
sends nothing more S wall seconds after its control started; --iq-step A: S seconds after, its
torque current reference jumps by A (a faulty controller). Prints {"ready": true} once on the
bus, and one JSON line at the end (after --duration, or at SIGTERM).
"""
import argparse
import json
import math
import os
import signal
import sys
import time
import tomllib

import can
import cantools

sys.path.insert(0, os.path.dirname(__file__))
from ivp import PAPER_MOTOR, Profile  # noqa: E402
from device_emulator import crc8_j1850, initial_of, operating_point  # noqa: E402

STOP, RUN = 0, 1
REF_DATA_ID = [0x3C]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bus", default="vcan0")
    ap.add_argument("--dbc", required=True)
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--period", type=float, default=0.001)
    ap.add_argument("--time-scale", type=float, default=1.0)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--feedback-timeout", type=float, default=0.05)
    ap.add_argument("--silent-after", type=float, default=math.inf)
    ap.add_argument("--iq-step-at", type=float, default=math.inf)
    ap.add_argument("--iq-step", type=float, default=0.0)
    a = ap.parse_args()

    db = cantools.database.load_file(a.dbc, strict=True)
    ref = db.get_message_by_name("ECU_CurrentRef")
    fb = db.get_message_by_name("ECU_Feedback")
    with open(a.scenario, "rb") as f:
        sc = tomllib.load(f)
    motor = dict(PAPER_MOTOR)
    motor.update(sc.get("motor", {}))
    drive = sc["drive"]
    kp, ki, u2 = float(drive["kp"]), float(drive["ki"]), float(drive["u2_0"])
    iq_limit = drive.get("iq_limit")
    kappa = Profile(sc.get("kappa", 1.0))
    w_ref = Profile(sc["speed_ref"])
    load = Profile(sc["load"])
    ini = sc.get("initial")
    if ini:
        iq0 = float(ini["iq"])
    else:
        _, iq0 = operating_point(motor, sc, load(0.0))
    integral = iq0 / ki
    h = a.period * a.time_scale

    bus = can.interface.Bus(channel=a.bus, interface="socketcan", receive_own_messages=False)
    bus.set_filters([{"can_id": fb.frame_id, "can_mask": 0x1FFFFFFF, "extended": True}])
    print(json.dumps({"ready": True}), flush=True)

    counter = 0
    last_fb_counter = None
    speed = None
    last_valid = None
    control0 = None
    controlling = False
    safe = False
    sent = received = accepted = refused = 0
    t0 = time.monotonic()
    next_send = t0
    end = t0 + a.duration
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))

    def send(slip, i_d, i_q, run):
        nonlocal counter, sent
        values = {"ECU_Slip": slip, "ECU_IdRef": i_d, "ECU_IqRef": i_q, "ECU_Run": run,
                  "ECU_RefCounter": counter, "ECU_RefCrc": 0}
        data = bytearray(ref.encode(values, strict=False))
        data[7] = crc8_j1850(REF_DATA_ID + list(data[:7]))
        bus.send(can.Message(arbitration_id=ref.frame_id, is_extended_id=True, data=bytes(data)))
        sent += 1
        counter = (counter + 1) % 16

    while True:
        now = time.monotonic()
        if now >= end or stopping:
            break
        msg = bus.recv(timeout=max(0.0, next_send - now))
        if msg is not None and msg.arbitration_id == fb.frame_id and msg.is_extended_id:
            received += 1
            d = bytes(msg.data)
            x = 0
            for b in d[:7]:
                x ^= b
            ok = len(d) == 8 and x == d[7]
            v = fb.decode(d, decode_choices=False) if ok else None
            if ok and v["ECU_FbCounter"] == last_fb_counter:
                ok = False
            if not ok:
                refused += 1
            else:
                accepted += 1
                last_fb_counter = v["ECU_FbCounter"]
                speed = v["ECU_SpeedRpm"] * math.pi / 30.0
                last_valid = time.monotonic()
                if control0 is None and not safe:
                    control0 = last_valid
                    controlling = True
        now = time.monotonic()
        if controlling and now - last_valid > a.feedback_timeout:
            controlling, safe = False, True
        if now < next_send:
            continue
        next_send += a.period
        if next_send < now - 10 * a.period:
            next_send = now + a.period
        if control0 is not None and now - control0 >= a.silent_after:
            continue
        if not controlling:
            send(0.0, 0.0, 0.0, STOP)
            continue
        t = (now - control0) * a.time_scale
        e = w_ref(t) - speed
        unclamped = kp * e + ki * integral
        u3, sat = unclamped, False
        if iq_limit is not None and abs(unclamped) > iq_limit:
            u3, sat = math.copysign(iq_limit, unclamped), True
        if not (sat and e * unclamped > 0.0):
            integral += h * e
        if now - control0 >= a.iq_step_at:
            u3 += a.iq_step
        c1_hat = kappa(t) * motor["c1"]
        send(c1_hat * u3 / u2, u2, u3, RUN)
    bus.shutdown()
    print(json.dumps({
        "sent": sent, "received": received, "accepted": accepted, "refused": refused,
        "controlling": controlling, "safe": safe, "speed": speed,
    }), flush=True)


if __name__ == "__main__":
    main()
