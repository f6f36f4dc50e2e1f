#!/usr/bin/env python3
"""A second, independent continuation of the rig's equilibrium branch: AUTO-07p.

Reads the drive from a `rig predict --json` file (only `system` and `load_max_nm`: the motor,
the drive, w_ref and kappa), continues the equilibrium branch of the closed loop (8)-(11)
(`auto07p_ifoc.f90`, written from the equations as printed) in the load torque T_m with
AUTO-07p, from the zero-torque equilibrium up to `load_max_nm`, and writes every fold (LP) and
Hopf point (HB) AUTO detects along the way as JSON:

    {"lp": [{"load_nm", "r", "x"}], "hb": [{"load_nm", "r", "x", "omega", "period"}],
     "seconds": S, "auto_dir": D}

in the order AUTO meets them along the branch. r = x4 / u2_0; omega = 2 pi / period, the
period AUTO reports at a Hopf point (PAR(11), the PERIOD column of its bifurcation diagram).
Nothing of the rig's closed forms is used.

The continuation runs in two legs: up to r = 4 (past both folds for every kappa: the fold
currents of (48) stay below 1) with steps of at most 0.005 in AUTO's arclength, so that a Hopf
point right next to a fold is not stepped over, then on to load_max with steps up to 0.5.

Exit codes: 0 done, 2 bad input, 3 AUTO-07p or its Fortran compiler missing (install them with
`bash scripts/crosscheck/auto07p_setup.sh`), 4 the continuation did not complete.
"""

import argparse
import contextlib
import io
import json
import math
import os
import shutil
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
EQUATIONS = os.path.join(HERE, "auto07p_ifoc.f90")
R_FINE = 4.0


def fail(code, msg):
    print(f"auto07p_witness: {msg}", file=sys.stderr)
    sys.exit(code)


def find_auto():
    auto_dir = os.environ.get("AUTO_DIR", "/usr/lib/auto-07p")
    if not os.path.isfile(os.path.join(auto_dir, "python", "auto", "__init__.py")):
        fail(3, f"AUTO-07p not found at {auto_dir} (set AUTO_DIR, or run "
                "`bash scripts/crosscheck/auto07p_setup.sh`, which apt-installs auto-07p)")
    if shutil.which("gfortran") is None:
        fail(3, "gfortran not found: AUTO-07p compiles the equations with it (run "
                "`bash scripts/crosscheck/auto07p_setup.sh`)")
    sys.path.insert(0, os.path.join(auto_dir, "python"))
    return auto_dir


def load_system(path):
    try:
        with open(path) as f:
            p = json.load(f)
        s = p["system"]
        m, d = s["motor"], s["drive"]
        vals = {
            "c1": m["c1"], "c2": m["c2"], "c3": m["c3"], "c4": m["c4"], "c5": m["c5"],
            "u2_0": d["u2_0"], "kp": d["kp"], "ki": d["ki"],
            "w_ref": s["w_ref"], "kappa": s["kappa"], "load_max_nm": p["load_max_nm"],
        }
    except (OSError, ValueError, KeyError, TypeError) as e:
        fail(2, f"{path}: not a `rig predict --json` output: {e}")
    for k, v in vals.items():
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            fail(2, f"{path}: {k} = {v!r} is not a finite number")
    return vals


def num(v):
    """A number from AUTO's point data (a scalar, or a one-element array for a state)."""
    try:
        return float(v)
    except TypeError:
        return float(v[0])


def last_point(leg):
    """The last row of a run's bifurcation diagram."""
    br = leg[-1]
    return br[len(br) - 1]


def special_points(leg):
    """The LP and HB rows of a run's bifurcation diagram (AUTO's b-file, read row by row: the
    labelled solutions of the s-file are not read, AUTO's reader of them fails under numpy 2)."""
    lp, hb = [], []
    for br in leg:
        for i in range(len(br)):
            pt = br[i]
            ty = pt["TY name"]
            if ty not in ("LP", "HB"):
                continue
            x = [num(pt[f"U({k})"]) for k in range(1, 5)]
            rec = {"load_nm": num(pt["PAR(1)"]), "r": num(pt["PAR(14)"]), "x": x}
            if ty == "LP":
                lp.append(rec)
            else:
                period = num(pt["PERIOD"])
                rec["period"] = period
                rec["omega"] = 2.0 * math.pi / period if period > 0 else None
                hb.append(rec)
    return lp, hb


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("predict_json", help="output of `rig predict --json`")
    ap.add_argument("--out", required=True, help="where to write the AUTO points (JSON)")
    ap.add_argument("--log", help="where to write AUTO's own output (default: discarded)")
    args = ap.parse_args()

    s = load_system(args.predict_json)
    auto_dir = find_auto()
    import auto  # noqa: E402  (from AUTO_DIR, found above)

    t0 = time.monotonic()
    tm0 = -s["c3"] / s["c4"] * s["w_ref"]
    if not s["load_max_nm"] > tm0:
        fail(2, f"load_max_nm = {s['load_max_nm']} must be above the zero-torque load {tm0}")
    par = {1: tm0, 2: s["c1"], 3: s["c2"], 4: s["c3"], 5: s["c4"], 6: s["c5"],
           7: s["u2_0"], 8: s["kp"], 9: s["ki"], 12: s["w_ref"], 13: s["kappa"], 14: 0.0}
    u0 = {1: 0.0, 2: s["c2"] / s["c1"] * s["u2_0"], 3: 0.0, 4: 0.0}
    common = dict(NDIM=4, IPS=1, ILP=1, ISP=1, ISW=1, ICP=[1, 14, 11], NTST=1, NCOL=1,
                  JAC=0, IAD=0, IID=0, NPAR=14, NPR=10**7, NMX=200_000,
                  EPSL=1e-10, EPSU=1e-10, EPSS=1e-8, ITMX=50, NWTN=5, ITNW=10,
                  DSMIN=1e-10)
    log = io.StringIO()
    work = tempfile.mkdtemp(prefix="ifoc-auto07p-")
    cwd = os.getcwd()
    try:
        shutil.copy(EQUATIONS, os.path.join(work, "ifoc.f90"))
        os.chdir(work)
        with contextlib.redirect_stdout(log):
            leg1 = auto.run(e="ifoc", U=u0, PAR=par, DS=1e-4, DSMAX=0.005,
                            UZSTOP={1: s["load_max_nm"], 14: R_FINE}, **common)
            legs = [leg1]
            last = last_point(leg1)
            if last["TY name"] == "UZ" and num(last["PAR(1)"]) < s["load_max_nm"] * (1 - 1e-12):
                legs.append(auto.run(leg1, IRS=last["LAB"], DS=1e-3, DSMAX=0.5,
                                     UZSTOP={1: s["load_max_nm"]}, **common))
        end = last_point(legs[-1])
    except Exception as e:  # AUTO reports compile and run failures as exceptions
        os.chdir(cwd)
        fail(4, f"AUTO-07p failed: {e}\n{log.getvalue()[-4000:]}")
    finally:
        os.chdir(cwd)
        if args.log:
            with open(args.log, "w") as f:
                f.write(log.getvalue())
        shutil.rmtree(work, ignore_errors=True)
    if not (end["TY name"] == "UZ" and abs(num(end["PAR(1)"]) - s["load_max_nm"])
            <= 1e-9 * max(1.0, abs(s["load_max_nm"]))):
        fail(4, f"the continuation stopped at T_m = {num(end['PAR(1)'])} ({end['TY name']}) "
                f"before load_max = {s['load_max_nm']}\n{log.getvalue()[-4000:]}")
    lp, hb = [], []
    for leg in legs:
        a, b = special_points(leg)
        lp += a
        hb += b
    out = {"lp": lp, "hb": hb,
           "seconds": time.monotonic() - t0, "auto_dir": auto_dir}
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)
    print(f"AUTO-07p: {len(lp)} LP, {len(hb)} HB up to T_m = {s['load_max_nm']} N m "
          f"in {out['seconds']:.2f} s")


if __name__ == "__main__":
    main()
