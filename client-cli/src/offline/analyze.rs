//! `pendulab analyze`: the linear analysis at one equilibrium, as JSON or as a table.

use std::io::Write;

use anyhow::Context;
use pendulab_protocol::Analysis;

use crate::offline::args::AnalyzeArgs;
use crate::offline::config::{self, Overrides};
use crate::CliError;

/// Builds the configuration, analyzes it and prints the result to `out`.
pub fn run(args: &AnalyzeArgs, out: &mut impl Write) -> Result<(), CliError> {
    let cfg = config::build(&args.config, Overrides::default())?;
    let analysis = pendulab_control::analysis::analyze(&cfg, args.theta1)?;
    if args.json {
        serde_json::to_writer(&mut *out, &analysis).context("writing JSON")?;
        writeln!(out).context("writing JSON")?;
    } else {
        write_table(out, &args.config.preset, &analysis).context("writing the table")?;
    }
    Ok(())
}

const STATE: [&str; 4] = ["θ1", "ω1", "θ2", "ω2"];

fn matrix(
    w: &mut impl Write,
    name: &str,
    note: &str,
    m: &[Vec<f64>],
    rows: &[&str],
    cols: &[&str],
) -> std::io::Result<()> {
    writeln!(w, "\n{name}  ({note})")?;
    write!(w, "  {:>6}", "")?;
    for c in cols {
        write!(w, " {c:>14}")?;
    }
    writeln!(w)?;
    for (label, row) in rows.iter().zip(m) {
        write!(w, "  {label:>6}")?;
        for v in row {
            write!(w, " {v:>14.6e}")?;
        }
        writeln!(w)?;
    }
    Ok(())
}

fn poles(w: &mut impl Write, z: &[[f64; 2]], s: &[[f64; 2]]) -> std::io::Result<()> {
    writeln!(
        w,
        "\nclosed-loop poles  (eigenvalues of Φ − ΓK; s = ln(z)/Ts)"
    )?;
    writeln!(
        w,
        "  {:>14} {:>14} {:>10}   {:>14} {:>14}",
        "Re z", "Im z", "|z|", "Re s (1/s)", "Im s (rad/s)"
    )?;
    for (zi, si) in z.iter().zip(s) {
        writeln!(
            w,
            "  {:>14.9} {:>14.9} {:>10.7}   {:>14.6} {:>14.6}",
            zi[0],
            zi[1],
            zi[0].hypot(zi[1]),
            si[0],
            si[1]
        )?;
    }
    Ok(())
}

/// The readable form of an [`Analysis`]: every matrix labelled by state, every number with
/// its unit.
pub fn write_table(w: &mut impl Write, preset: &str, a: &Analysis) -> std::io::Result<()> {
    writeln!(
        w,
        "pendulab analyze — preset {preset}, controller {}, Ts = {} s",
        a.controller, a.ts
    )?;
    writeln!(
        w,
        "equilibrium: θ1 = {:.6} rad ({:.2}°), ω1 = 0, θ2 = π/2, ω2 = 0",
        a.theta1,
        a.theta1.to_degrees()
    )?;
    writeln!(
        w,
        "state x = [θ1 (rad), ω1 (rad/s), θ2 (rad), ω2 (rad/s)], input u (N·m), SI units"
    )?;
    writeln!(w, "\nu0 (equilibrium torque)   {:.6} N·m", a.u0)?;
    let deriv = ["dθ1/dt", "dω1/dt", "dθ2/dt", "dω2/dt"];
    matrix(w, "F = ∂f/∂x", "continuous, eq. 16", &a.f, &deriv, &STATE)?;
    matrix(
        w,
        "G = ∂f/∂u",
        "continuous, eq. 16; rad/s² per N·m in the ω rows",
        &a.g,
        &deriv,
        &["u"],
    )?;
    matrix(
        w,
        "Φ = e^(F·Ts)",
        "zero-order hold, eq. 20",
        &a.phi,
        &STATE,
        &STATE,
    )?;
    matrix(w, "Γ", "zero-order hold, eq. 20", &a.gamma, &STATE, &["u"])?;
    writeln!(w, "\nopen-loop poles (eigenvalues of F, 1/s)")?;
    for p in &a.open_loop_poles_s {
        writeln!(w, "  {:>14.6} {:+14.6}i", p[0], p[1])?;
    }
    if a.k.is_empty() {
        writeln!(w, "\nK: none (open loop)")?;
    } else {
        writeln!(w, "\nK  (u = u_ss − K(x̂ − r); eq. 29 for LQR)")?;
        let units = ["N·m/rad", "N·m·s/rad", "N·m/rad", "N·m·s/rad"];
        for ((s, k), unit) in STATE.iter().zip(&a.k).zip(units) {
            writeln!(w, "  K[{s}] = {k:>14.6} {unit}")?;
        }
    }
    poles(w, &a.closed_loop_poles, &a.closed_loop_poles_s)?;
    if let Some(r) = a.riccati_residual {
        writeln!(w, "\nRiccati residual (relative, eq. 27)   {r:.3e}")?;
    }
    writeln!(
        w,
        "\ncontrollability  rank {} of 4, condition number {:.4e}",
        a.controllability_rank, a.controllability_condition
    )?;
    writeln!(
        w,
        "observability    rank {} of 4, condition number {:.4e}",
        a.observability_rank, a.observability_condition
    )?;
    matrix(
        w,
        "Kalman gain L = P⁻Hᵀ(HP⁻Hᵀ + R)⁻¹",
        "steady state of the EKF with Φe = I + Ts·F; per rad of innovation",
        &a.kalman_gain,
        &STATE,
        &["y1 = θ1", "y2 = θ2"],
    )?;
    Ok(())
}
