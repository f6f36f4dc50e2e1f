#!/usr/bin/env python3
"""A current-fed inverter and its motor on a CAN bus, speaking profiles/example_inverter.dbc.

Built on python-can and cantools only, and on scipy for the motor: the model (1)-(3) of
Bazanella & Reginatto (2000), with the load torque of a scenario file, integrated by scipy's
dopri5 between frames. It shares no code with the rig: the device's protocol is written here
from its DBC and its documentation below.

Protocol (what the device does):
  - INV_Status every --period seconds of wall time: page 0 (speed in rpm as a float, state);
    every 100th period also page 1 (DC link, temperature, fault code) right after. The 4-bit
    INV_StatusCounter steps by one per frame; INV_StatusChecksum is the low byte of the sum of
    bytes 0..6.
  - INV_Cmd from the controller: accepted only with a valid checksum (CRC-8 SAE J1850 over the
    data id 0x0A and bytes 0..6) and a counter that moved on. INV_EnableCmd: Reset clears a
    trip (state Off), Disable makes the state Ready (from Off), Enable makes it Running (from
    Ready). While Running the references drive the motor; otherwise the currents are zero.
  - No valid command for --command-timeout seconds while Running: state Tripped, fault
    CommandTimeout, currents zero.
  - --silent-after S: no INV_Status any more S seconds of wall time after it was first enabled
    (the run's start: its controller has heard it and commands it, however long that took to
    start), while it still takes commands. Never, if it is never enabled.

    device_emulator.py --bus vcan0 --dbc profiles/example_inverter.dbc [--scenario S.toml]
        [--time-scale 1.0] [--period 0.001] [--duration 10] [--command-timeout 0.05]
        [--bad-checksum-every N] [--skip-counter-every N] [--silent-after S]

--time-scale is the simulated seconds per wall second of the motor (the rig's --time-scale).
The motor starts at the scenario's [initial] state (x1, x2, w), or without one at the
scenario's operating point (the drive's equilibrium of lowest current at the load, speed
reference and κ of t = 0, found here with scipy's brentq; at rest without a scenario), and its
clock, which the load profile runs on, starts when the device is first enabled (Running): the
device's t = 0 is the run's start, as a bench whose load machine starts with the drive.
Prints {"ready": true} once it is on the bus, and one JSON line at the end (after --duration
seconds, or at SIGTERM): frames sent and received, commands accepted and refused,
final state and speed; then it exits 0, a SIGTERM after the end included.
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
import numpy as np
from scipy.integrate import ode
from scipy.optimize import brentq

sys.path.insert(0, os.path.dirname(__file__))
from ivp import PAPER_MOTOR, Profile  # noqa: E402  (the scenario's load profile, read independently)

OFF, READY, RUNNING, TRIPPED = 0, 1, 2, 3
DISABLE, ENABLE, RESET = 0, 1, 2
NO_FAULT, COMMAND_TIMEOUT = 0, 4
CMD_DATA_ID = [0x0A]


def crc8_j1850(data):
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def initial_of(v):
    """A scenario value at t = 0: a number, or a table's `initial`."""
    return float(v["initial"]) if isinstance(v, dict) else float(v)


def operating_point(motor, sc, t_m):
    """The equilibrium of lowest q-axis current of the motor (1)-(3) under the IFOC law
    (u1 = kappa c1 u3 / u2_0, u2 = u2_0) at speed w_ref and load t_m: the fluxes solve (1)-(2)
    for constant inputs, and u3 makes the electrical torque balance load and friction. Returns
    the state [x1, x2, w] and u3."""
    c1, c2, c3, c4, c5 = (motor[k] for k in ("c1", "c2", "c3", "c4", "c5"))
    kappa = initial_of(sc.get("kappa", 1.0))
    w_ref = initial_of(sc["speed_ref"])
    u2 = float(sc["drive"]["u2_0"])

    def fluxes(u3):
        u1 = kappa * c1 * u3 / u2
        return np.linalg.solve([[-c1, -u1], [u1, -c1]], [-c2 * u3, -c2 * u2])

    def excess(u3):
        x1, x2 = fluxes(u3)
        return c5 * (x2 * u3 - x1 * u2) - (t_m + c3 * w_ref / c4)

    grid = np.linspace(0.0, 50.0, 20001)
    vals = [excess(u) for u in grid]
    for a, b, fa, fb in zip(grid, grid[1:], vals, vals[1:]):
        if fa == 0.0:
            u3 = a
            break
        if fa * fb < 0.0:
            u3 = brentq(excess, a, b, xtol=1e-14)
            break
    else:
        raise SystemExit(f"no operating point up to u3 = 50 A at load {t_m}")
    x1, x2 = fluxes(u3)
    return [float(x1), float(x2), w_ref], float(u3)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bus", default="vcan0")
    ap.add_argument("--dbc", required=True)
    ap.add_argument("--scenario")
    ap.add_argument("--time-scale", type=float, default=1.0)
    ap.add_argument("--period", type=float, default=0.001)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--command-timeout", type=float, default=0.05)
    ap.add_argument("--bad-checksum-every", type=int, default=0)
    ap.add_argument("--skip-counter-every", type=int, default=0)
    ap.add_argument("--silent-after", type=float, default=math.inf)
    a = ap.parse_args()

    db = cantools.database.load_file(a.dbc, strict=True)
    status = db.get_message_by_name("INV_Status")
    cmd = db.get_message_by_name("INV_Cmd")
    motor = dict(PAPER_MOTOR)
    load = Profile(0.0)
    x0 = [0.0, 0.0, 0.0]
    if a.scenario:
        with open(a.scenario, "rb") as f:
            sc = tomllib.load(f)
        motor.update(sc.get("motor", {}))
        load = Profile(sc["load"])
        ini = sc.get("initial")
        if ini:
            x0 = [float(ini["x1"]), float(ini["x2"]), float(ini["w"])]
        else:
            x0, _ = operating_point(motor, sc, load(0.0))
    c1, c2, c3, c4, c5 = (motor[k] for k in ("c1", "c2", "c3", "c4", "c5"))

    u = [0.0, 0.0, 0.0]  # slip (rad/s), i_d, i_q (A)

    def rhs(t, x):
        x1, x2, w = x
        te = c5 * (x2 * u[2] - x1 * u[1])
        return [
            -c1 * x1 - u[0] * x2 + c2 * u[2],
            -c1 * x2 + u[0] * x1 + c2 * u[1],
            -c3 * w + c4 * (te - load(t)),
        ]

    integ = ode(rhs).set_integrator("dopri5", rtol=1e-8, atol=1e-10, nsteps=100000)
    integ.set_initial_value(x0, 0.0)

    def advance(t):
        """The motor to its time t. Only forward: the motor's clock stands still until the first
        enable and two readings of it can be equal, and dopri5 fails on an empty interval ("step
        size becomes too small"). A real failure ends the emulator, saying where."""
        if t <= integ.t:
            return
        t_from = integ.t
        integ.integrate(t)
        if not integ.successful():
            raise SystemExit(
                f"device_emulator: the motor's integration failed from t = {t_from} to {t} s "
                f"(dopri5 status {integ.get_return_code()}, state {list(integ.y)}, inputs {u})")

    bus = can.interface.Bus(channel=a.bus, interface="socketcan", receive_own_messages=False)
    bus.set_filters([{"can_id": cmd.frame_id, "can_mask": 0x1FFFFFFF, "extended": True}])

    # Imports and set-up can take seconds on a slow host: say when the device is on the bus.
    print(json.dumps({"ready": True}), flush=True)
    state, fault = READY, NO_FAULT
    counter = 0
    last_cmd_counter = None
    last_valid = None
    sent = received = accepted = refused = 0
    t0 = time.monotonic()
    next_send = t0
    # The motor's clock: still until the first enable, then wall time since it, scaled.
    run0 = []

    def motor_time(now):
        return (now - run0[0]) * a.time_scale if run0 else 0.0
    n = 0

    def status_frame(page):
        nonlocal counter, sent
        x1, x2, w = integ.y
        values = {"INV_Page": page, "INV_StatusCounter": counter, "INV_StatusChecksum": 0}
        if page == 0:
            values.update(INV_SpeedRpm=w * 60.0 / (2 * math.pi), INV_State=state)
        else:
            values.update(INV_DcLink=560.0, INV_Temp=35.0, INV_FaultCode=fault)
        data = bytearray(status.encode(values, strict=False))
        data[7] = sum(data[:7]) & 0xFF
        if a.bad_checksum_every and (sent + 1) % a.bad_checksum_every == 0:
            data[7] ^= 0x01
        bus.send(can.Message(arbitration_id=status.frame_id, is_extended_id=True, data=bytes(data)))
        sent += 1
        step = 2 if a.skip_counter_every and sent % a.skip_counter_every == 0 else 1
        counter = (counter + step) % 16

    end = t0 + a.duration
    # SIGTERM ends the run early, with its summary.
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    while True:
        now = time.monotonic()
        if now >= end or stopping:
            break
        # Commands until the next status is due.
        msg = bus.recv(timeout=max(0.0, next_send - now))
        if msg is not None and msg.arbitration_id == cmd.frame_id and msg.is_extended_id:
            received += 1
            d = bytes(msg.data)
            ok = len(d) == 8 and crc8_j1850(CMD_DATA_ID + list(d[:7])) == d[7]
            v = cmd.decode(d, decode_choices=False) if ok else None
            if ok and v["INV_CmdCounter"] == last_cmd_counter:
                ok = False
            if not ok:
                refused += 1
            else:
                accepted += 1
                last_cmd_counter = v["INV_CmdCounter"]
                last_valid = time.monotonic()
                # The command acts from its arrival (the kernel's receive stamp, wall clock),
                # not from when this loop got to it: a pause of the loop (tens of ms to a
                # second on an emulated machine) does not hold the previous command, or the
                # enable's zero current, on the motor for its length.
                arrival = min(last_valid, msg.timestamp - (time.time() - time.monotonic()))
                en = v["INV_EnableCmd"]
                if en == RESET and state == TRIPPED:
                    state, fault = OFF, NO_FAULT
                elif en == DISABLE:
                    state = READY if state in (OFF, RUNNING, READY) else state
                elif en == ENABLE and state == READY:
                    state = RUNNING
                    if not run0:
                        run0.append(arrival)
                advance(motor_time(arrival))
                refs = [v["INV_SlipFreq"], v["INV_IdRef"], v["INV_IqRef"]]
                u[:] = refs if state == RUNNING else [0.0, 0.0, 0.0]
                integ.set_initial_value(integ.y, integ.t)
        now = time.monotonic()
        if state == RUNNING and last_valid is not None and now - last_valid > a.command_timeout:
            state, fault = TRIPPED, COMMAND_TIMEOUT
            advance(motor_time(now))
            u[:] = [0.0, 0.0, 0.0]
            integ.set_initial_value(integ.y, integ.t)
        if now >= next_send:
            advance(motor_time(now))
            if not run0 or now - run0[0] < a.silent_after:
                status_frame(0)
                if n % 100 == 99:
                    status_frame(1)
            n += 1
            next_send += a.period
            if next_send < now - 10 * a.period:
                # Far behind (the host stalled): carry on from now rather than burst.
                next_send = now + a.period
    # The run is over: a SIGTERM from now on has nothing left to stop. Ignored, not left to the
    # handler, which the interpreter's shutdown (seconds on an emulated machine) puts back to the
    # default action, killing the process after its summary.
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    bus.shutdown()
    x1, x2, w = integ.y
    print(json.dumps({
        "sent": sent, "received": received, "accepted": accepted, "refused": refused,
        "state": state, "fault": fault, "speed": w, "periods": n,
    }), flush=True)


if __name__ == "__main__":
    main()
