//! Human-readable renderings of the rig's results.

use ifoc_theory::hopf::Stability;
use ifoc_theory::Prediction;
use std::fmt::Write;

fn stability_word(s: Stability) -> &'static str {
    match s {
        Stability::Stable => "stable",
        Stability::Unstable => "UNSTABLE",
        Stability::Critical => "critical",
    }
}

/// The table `rig predict` prints.
pub fn prediction_table(p: &Prediction) -> String {
    let cl = &p.system;
    let m = &cl.motor;
    let d = &cl.drive;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "IFOC prediction (Bazanella & Reginatto 2000, corrected where noted)"
    );
    let _ = writeln!(
        s,
        "motor   c1 = {} 1/s  c2 = {} H/s  c3 = {} 1/s  c4 = {} 1/(kg m²)  c5 = {}",
        m.c1, m.c2, m.c3, m.c4, m.c5
    );
    let _ = writeln!(
        s,
        "drive   u2⁰ = {} A  kp = {} A·s/rad  ki = {} A/rad  w_ref = {} rad/s  κ = {}  (ĉ1 = {:.4} 1/s)",
        d.u2_0,
        d.kp,
        d.ki,
        cl.w_ref,
        cl.kappa,
        cl.kappa * m.c1
    );
    let _ = writeln!(
        s,
        "load    T_m = {:.4} N·m   T_e = {:.4} N·m   r* = {:.6}   (1 unit of r* = {:.4} N·m)",
        p.load_nm, p.electrical_torque_nm, p.r_star, p.torque_scale_nm
    );
    let _ = writeln!(s);
    let _ = writeln!(s, "equilibria ({}):", p.equilibria.len());
    let _ = writeln!(
        s,
        "  {:>3} {:>10} {:>10} {:>10} {:>9} {:>10}  {:<9} {:<11}",
        "#", "r", "u3 (A)", "slip r/s", "|ψ| (Wb)", "max Re λ", "local", "Theorem 1"
    );
    for (i, e) in p.equilibria.iter().enumerate() {
        let op = if p.operating_point == Some(i) {
            "← operating point"
        } else {
            ""
        };
        let cert = if e.certificate.holds {
            "certified"
        } else {
            "no"
        };
        let _ = writeln!(
            s,
            "  {:>3} {:>10.6} {:>10.4} {:>10.4} {:>9.5} {:>10.4}  {:<9} {:<11} {}",
            i,
            e.r,
            e.iq,
            e.slip,
            e.flux,
            e.eigenvalues[0][0],
            stability_word(e.stability),
            cert,
            op
        );
    }
    let _ = writeln!(s);
    match &p.folds {
        Some(f) => {
            let _ = writeln!(s, "saddle-node folds (κ > 3):");
            let _ = writeln!(
                s,
                "  jump UP   on a rising load at  T_m = {:>9.4} N·m   (r* = {:.6}, r1 = {:.6})",
                f.load_up_nm, f.r_star_up, f.r[0]
            );
            let _ = writeln!(
                s,
                "  jump DOWN on a falling load at T_m = {:>9.4} N·m   (r* = {:.6}, r2 = {:.6})",
                f.load_down_nm, f.r_star_down, f.r[1]
            );
            let _ = writeln!(s, "  hysteresis width {:.4} N·m", f.hysteresis_nm);
        }
        None => {
            let _ = writeln!(
                s,
                "saddle-node folds: none (κ ≤ 3: a unique equilibrium at every load)"
            );
        }
    }
    let _ = writeln!(s);
    match p.operating_point.map(|i| &p.equilibria[i]) {
        Some(e) if e.certificate.holds => {
            let (lo, hi) = e.certificate.m_interval.unwrap_or((f64::NAN, f64::NAN));
            let _ = writeln!(
                s,
                "Theorem 1: globally asymptotically stable (Q(m) ≻ 0 for m in ({lo:.4e}, {hi:.4e}); m0 = {:.4e})",
                e.certificate.m0
            );
        }
        Some(_) => {
            let _ = writeln!(
                s,
                "Theorem 1: no certificate at the operating point (test inconclusive)"
            );
        }
        None => {
            let _ = writeln!(s, "Theorem 1: no stable operating point");
        }
    }
    match &p.margin {
        Some(mg) => {
            let _ = writeln!(
                s,
                "robustness margin at this load: κ in [{:.4}, {:.4}]{}",
                mg.kappa_low,
                mg.kappa_high,
                if mg.kappa_low <= mg.kappa_search[0] || mg.kappa_high >= mg.kappa_search[1] {
                    format!(
                        " (search limited to [{}, {}])",
                        mg.kappa_search[0], mg.kappa_search[1]
                    )
                } else {
                    String::new()
                }
            );
        }
        None => {
            let _ = writeln!(
                s,
                "robustness margin at this load: none (κ = 1 not certified)"
            );
        }
    }
    let _ = writeln!(s);
    if p.hopf.is_empty() {
        let _ = writeln!(
            s,
            "Hopf crossings: none on any branch for loads up to {:.3} N·m",
            p.load_max_nm
        );
    } else {
        let _ = writeln!(
            s,
            "Hopf crossings (a complex pair on the imaginary axis), all branches, loads up to {:.3} N·m:",
            p.load_max_nm
        );
        let _ = writeln!(
            s,
            "  {:>9} {:>9} {:>9} {:>10} {:>9}  {:<6}  {:<44} other eigenvalues (1/s)",
            "T_m N·m", "r*", "r", "ω rad/s", "f Hz", "branch", "as the current rises"
        );
        for h in &p.hopf {
            let what = match (h.changes_stability, h.pair_enters_rhp_with_rising_r) {
                (true, true) => "stability lost",
                (true, false) => "stability regained",
                (false, true) => "pair enters RHP (equilibrium stays unstable)",
                (false, false) => "pair leaves RHP (equilibrium stays unstable)",
            };
            let others: Vec<String> = h
                .other_eigenvalues
                .iter()
                .map(|[re, im]| {
                    if *im == 0.0 {
                        format!("{re:.4}")
                    } else {
                        format!("{re:.4}{im:+.4}i")
                    }
                })
                .collect();
            let _ = writeln!(
                s,
                "  {:>9.4} {:>9.6} {:>9.6} {:>10.3} {:>9.3}  {:<6}  {:<44} {}",
                h.load_nm,
                h.r_star,
                h.r,
                h.omega,
                h.omega / std::f64::consts::TAU,
                h.branch.name(),
                what,
                others.join(", ")
            );
        }
    }
    s
}

/// The table `rig sweep` prints.
pub fn sweep_table(r: &crate::experiment::sweep::SweepReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "slow passage through the {} fold of {}: static fold at T_m = {:.4} N·m",
        match r.direction {
            crate::experiment::analysis::Direction::Up => "upper",
            crate::experiment::analysis::Direction::Down => "lower",
        },
        r.scenario,
        r.static_fold_nm
    );
    let _ = writeln!(
        s,
        "  {:>12} {:>14} {:>12}",
        "rate N·m/s", "jump T_m N·m", "delay N·m"
    );
    for p in &r.points {
        match (p.jump_load_nm, p.delay_nm) {
            (Some(l), Some(d)) => {
                let note = if p.possible {
                    ""
                } else {
                    "  not a passage: wrong side of the fold, left out of the fit"
                };
                let _ = writeln!(s, "  {:>12.5} {:>14.5} {:>12.5}{note}", p.rate_nm_s, l, d);
            }
            _ => {
                let _ = writeln!(s, "  {:>12.5} {:>14} {:>12}", p.rate_nm_s, "no jump", "–");
            }
        }
    }
    match (&r.fit, r.extrapolation_error) {
        (Some(f), Some(e)) => {
            let _ = writeln!(
                s,
                "fit T_jump = T0 + a·rate^p ({}): T0 = {:.5} N·m, a = {:.4}, p = {:.3} (rms {:.2e} N·m)",
                match r.direction {
                    crate::experiment::analysis::Direction::Up => "rising: a ≥ 0, T0 ≥ fold",
                    crate::experiment::analysis::Direction::Down => "falling: a ≤ 0, T0 ≤ fold",
                },
                f.t0_nm,
                f.a,
                f.exponent,
                f.rms_nm
            );
            if f.t0_at_bound {
                let _ = writeln!(
                    s,
                    "  T0 held at the fold by its bound: without it the jumps extrapolate to {:.5} N·m, through the fold",
                    f.t0_free_nm
                );
            }
            if f.slope_at_bound {
                let _ = writeln!(
                    s,
                    "  a held at 0 by its bound: the measured jumps do not move with the rate the way a delay does"
                );
            }
            let _ = writeln!(
                s,
                "zero-rate extrapolation (without the fold bound) vs static fold: {:.3} % ({}; tolerance {:.1} %)",
                e * 100.0,
                if e <= crate::experiment::sweep::EXTRAPOLATION_TOLERANCE {
                    "pass"
                } else {
                    "FAIL"
                },
                crate::experiment::sweep::EXTRAPOLATION_TOLERANCE * 100.0
            );
        }
        _ if !r.static_fold_nm.is_finite() => {
            let _ = writeln!(
                s,
                "no static fold in this direction (κ ≤ 3): no delay law to fit"
            );
        }
        _ => {
            let _ = writeln!(
                s,
                "too few jumps on the possible side of the fold to fit the delay law (need three)"
            );
        }
    }
    if let Some(p) = r.loglog_exponent {
        let _ = writeln!(s, "log–log slope of the delay against the rate: {p:.3} (slow-passage theory: 2/3 as rate → 0)");
    }
    s
}
