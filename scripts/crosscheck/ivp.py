#!/usr/bin/env python3
"""Independent integration of a rig scenario with scipy's solve_ivp.

Reads the scenario TOML itself (tomllib), builds the continuous-time closed loop -- the motor
(1)-(3) of Bazanella & Reginatto (2000) under the IFOC law (4)-(6) with a continuous PI -- and
integrates it with solve_ivp. It shares no code with the rig: the profile semantics and the
equations are written again here from the paper and the scenario format, so that an error in the
rig's engine shows up as a disagreement.

    ivp.py SCENARIO --out trace.csv [--method LSODA|RK45|...] [--rtol 1e-8] [--atol 1e-10]
           [--max-step S] [--dt 1e-3] [--t-end S]

Writes a CSV with the rig's trace columns at times 0, dt, 2 dt, ... and prints a JSON line with
the wall time of the integration and the number of right-hand-side evaluations.
"""
import argparse
import json
import math
import sys
import time
import tomllib

import numpy as np
from scipy.integrate import solve_ivp

PAPER_MOTOR = dict(c1=13.67, c2=1.56, c3=0.59, c4=1176.0, c5=2.86)
DEFAULT_DRIVE = dict(u2_0=4.0, kp=0.1, ki=2.0)


class Profile:
    """Piecewise signal: an initial value and segments hold / ramp / step tiling time."""

    def __init__(self, spec):
        if isinstance(spec, (int, float)):
            self.initial, self.segments = float(spec), []
        else:
            self.initial = float(spec["initial"])
            self.segments = spec.get("segment", [])

    def __call__(self, t):
        v = self.initial
        for s in self.segments:
            if t < s["from"]:
                break
            kind, to = s["kind"], s.get("to", v)
            if kind == "step":
                v = to
            elif kind == "ramp":
                if t >= s["until"]:
                    v = to
                else:
                    v = v + (to - v) * (t - s["from"]) / (s["until"] - s["from"])
            if t < s["until"]:
                break
        return v

    def breaks(self):
        return sorted({float(s["from"]) for s in self.segments} | {float(s["until"]) for s in self.segments})


def no_load_equilibrium(m, d, kappa, w_ref, t_m):
    """Operating point: the stable root of lowest r of kappa r^3 - r* kappa^2 r^2 + kappa r - r* = 0."""
    te = t_m + m["c3"] / m["c4"] * w_ref
    r_star = te * m["c1"] / (m["c5"] * m["c2"] * d["u2_0"] ** 2)
    roots = np.roots([kappa, -r_star * kappa**2, kappa, -r_star])
    real = sorted(z.real for z in roots if abs(z.imag) < 1e-9)
    r = min(real, key=abs)
    u = d["u2_0"]
    flux = m["c2"] / m["c1"] * u
    den = 1 + kappa**2 * r**2
    x1 = flux * (1 - kappa) * r / den
    x2 = flux * (1 + kappa * r**2) / den
    iq = u * r
    return x1, x2, w_ref, iq


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--out", required=True)
    ap.add_argument("--method", default="LSODA")
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--atol", type=float, default=1e-10)
    ap.add_argument("--max-step", type=float, default=math.inf)
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--t-end", type=float, default=None)
    a = ap.parse_args()

    with open(a.scenario, "rb") as f:
        sc = tomllib.load(f)
    m = dict(PAPER_MOTOR, **sc.get("motor", {}))
    d = dict(DEFAULT_DRIVE, **{k: v for k, v in sc.get("drive", {}).items() if k != "iq_limit"})
    if "iq_limit" in sc.get("drive", {}):
        sys.exit("ivp.py: the continuous model has no current limit; drop iq_limit to compare")
    kappa, w_ref, load = Profile(sc["kappa"]), Profile(sc["speed_ref"]), Profile(sc["load"])
    t_end = a.t_end if a.t_end is not None else float(sc["duration"])

    if "initial" in sc:
        i = sc["initial"]
        x0 = (i["x1"], i["x2"], i["w"], i["iq"])
    else:
        x0 = no_load_equilibrium(m, d, kappa(0.0), w_ref(0.0), load(0.0))
    c1, c2, c3, c4, c5 = (m[k] for k in ("c1", "c2", "c3", "c4", "c5"))
    u2, kp, ki = d["u2_0"], d["kp"], d["ki"]
    # State: x1, x2 (Wb), w (rad/s), I = integral of the speed error (rad); u3 = kp e + ki I.
    integral0 = (x0[3] - kp * (w_ref(0.0) - x0[2])) / ki
    y0 = [x0[0], x0[1], x0[2], integral0]
    nfev = [0]

    def rhs(t, y):
        nfev[0] += 1
        x1, x2, w, integ = y
        e = w_ref(t) - w
        u3 = kp * e + ki * integ
        u1 = kappa(t) * c1 * u3 / u2
        te = c5 * (x2 * u3 - x1 * u2)
        return [
            -c1 * x1 - u1 * x2 + c2 * u3,
            -c1 * x2 + u1 * x1 + c2 * u2,
            -c3 * w + c4 * (te - load(t)),
            e,
        ]

    # Integrate piece by piece between profile breakpoints, so no step straddles a kink or a jump.
    breaks = [0.0] + [b for b in sorted(set(kappa.breaks() + w_ref.breaks() + load.breaks())) if 0 < b < t_end] + [t_end]
    n = int(round(t_end / a.dt))
    t_eval = np.linspace(0.0, n * a.dt, n + 1)
    ys = np.empty((4, n + 1))
    y = y0
    wall = time.perf_counter()
    for lo, hi in zip(breaks[:-1], breaks[1:]):
        mask = (t_eval >= lo) & (t_eval < hi)
        if hi == t_end:
            mask |= t_eval == t_eval[-1]
        # Evaluate at the output times of this piece and at its end, which starts the next one.
        times = t_eval[mask]
        if times.size == 0 or times[-1] < hi:
            times = np.append(times, hi)
        sol = solve_ivp(rhs, (lo, hi), y, method=a.method, rtol=a.rtol, atol=a.atol,
                        max_step=a.max_step, t_eval=times)
        if not sol.success:
            sys.exit(f"ivp.py: solve_ivp failed on [{lo}, {hi}]: {sol.message}")
        ys[:, mask] = sol.y[:, : mask.sum()]
        y = sol.y[:, -1]
    wall = time.perf_counter() - wall

    with open(a.out, "w") as f:
        f.write("t_s,x1_wb,x2_wb,w_rad_s,w_ref_rad_s,speed_error_rad_s,integral_rad,u1_rad_s,u2_a,u3_a,t_m_nm,t_e_nm,kappa,r\n")
        for k, t in enumerate(t_eval):
            x1, x2, w, integ = ys[:, k]
            e = w_ref(t) - w
            u3 = kp * e + ki * integ
            kap = kappa(t)
            u1 = kap * c1 * u3 / u2
            te = c5 * (x2 * u3 - x1 * u2)
            row = (t, x1, x2, w, w_ref(t), e, integ, u1, u2, u3, load(t), te, kap, u3 / u2)
            f.write(",".join(repr(float(v)) for v in row) + "\n")
    print(json.dumps({"method": a.method, "rtol": a.rtol, "max_step": a.max_step, "wall_s": wall,
                      "sim_s": t_end, "nfev": nfev[0]}))


if __name__ == "__main__":
    main()
