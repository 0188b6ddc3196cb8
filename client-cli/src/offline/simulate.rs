//! `pendulab simulate`: runs the maneuver on the simulated plant, streams the CSV, keeps a
//! decimated copy for the plot, prints the summary.

use std::fs::File;
use std::io::{BufWriter, Write};

use anyhow::Context;
use pendulab_control::closed_loop;
use pendulab_protocol::{ControllerSpec, RunConfig, RunSummary};

use crate::offline::args::SimulateArgs;
use crate::offline::config::{self, Overrides};
use crate::offline::csv::CsvSink;
use crate::offline::plot::{self, Decimator, PlotLabels};
use crate::output::PendingFile;
use crate::CliError;

/// Most points kept for the plot: ~1 000 px of width get a few buckets each (25 000 steps
/// end as ~1 600 buckets of 16 samples, ≤ 3 points per bucket).
const PLOT_POINTS: usize = 7500;

/// Validates everything, opens the outputs, runs, and writes the summary to `out`.
pub fn run(args: &SimulateArgs, out: &mut impl Write) -> Result<(), CliError> {
    let overrides = Overrides {
        estimator: args.estimator,
        duration_s: args.duration,
        seed: args.seed,
    };
    let cfg = config::build(&args.config, overrides)?;
    if let Some(p) = &args.plot {
        if !p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
            return Err(CliError::usage(format!(
                "--plot {}: the file name must end in .png",
                p.display()
            )));
        }
    }
    if let (Some(c), Some(p)) = (&args.csv, &args.plot) {
        if c == p {
            return Err(CliError::usage("--csv and --plot name the same file"));
        }
    }

    // Input is valid: now the files. Both exist only as temporary files until the end.
    let mut csv = match &args.csv {
        Some(path) => {
            let (pending, file) = PendingFile::create(path)?;
            let sink = CsvSink::new(BufWriter::new(file))
                .with_context(|| format!("cannot write {}", path.display()))?;
            Some((pending, sink))
        }
        None => None,
    };
    let png = match &args.plot {
        Some(path) => Some(PendingFile::create(path)?.0),
        None => None,
    };
    let mut decimator = png.as_ref().map(|_| Decimator::new(PLOT_POINTS));

    let summary = closed_loop::simulate(&cfg, |s| {
        if let Some((_, sink)) = &mut csv {
            sink.push(s);
        }
        if let Some(d) = &mut decimator {
            d.push(s);
        }
    })?;

    let csv = match csv {
        Some((pending, sink)) => {
            let file: File = sink
                .finish()
                .and_then(|w| w.into_inner().map_err(|e| e.into_error()))
                .with_context(|| format!("cannot write {}", pending.dest().display()))?;
            file.sync_all()
                .with_context(|| format!("cannot write {}", pending.dest().display()))?;
            Some(pending)
        }
        None => None,
    };
    if let (Some(pending), Some(d)) = (&png, decimator) {
        let labels = PlotLabels {
            title: plot_title(&args.config.preset, &cfg, summary.diverged),
            u_max_nm: cfg.loop_.u_max,
        };
        plot::render(pending.tmp_path(), &d.finish(), &labels)?;
    }
    for pending in csv.into_iter().chain(png) {
        let dest = pending.dest().to_path_buf();
        pending.commit()?;
        eprintln!("pendulab: wrote {}", dest.display());
    }

    if args.json {
        serde_json::to_writer(&mut *out, &summary).context("writing JSON")?;
        writeln!(out).context("writing JSON")?;
    } else {
        let heading = format!(
            "pendulab simulate — preset {}, {}",
            args.config.preset,
            describe_controller(&cfg.controller)
        );
        write_summary(out, &heading, &cfg, &summary).context("writing the summary")?;
    }
    if summary.diverged {
        return Err(CliError::RunFailed(
            summary
                .divergence
                .clone()
                .unwrap_or_else(|| "diverged".into()),
        ));
    }
    Ok(())
}

/// The controller in words, e.g. `LQG (EKF estimate), ρ = 10, η = 1`.
pub fn describe_controller(c: &ControllerSpec) -> String {
    let feed = if c.uses_true_state() {
        "true state"
    } else {
        "EKF estimate"
    };
    match c {
        ControllerSpec::Lqr(s) => format!("LQR ({feed}), ρ = {}, η = {}", s.rho, s.eta),
        ControllerSpec::Lqg(s) => format!("LQG ({feed}), ρ = {}, η = {}", s.rho, s.eta),
        ControllerSpec::PolePlacement(_) => format!("pole placement ({feed})"),
        ControllerSpec::OpenLoop(s) => format!("open loop, u = {} N·m", s.u),
        ControllerSpec::External(s) => format!(
            "external (offline: fallback {:?} every period), ρ = {}, η = {}",
            s.fallback, s.rho, s.eta
        ),
        ControllerSpec::SwingUp(s) => format!(
            "swing-up ({feed}), k_e = {}, catch {} / release {}, u_max = {} N·m",
            s.k_e, s.catch_level, s.release_level, s.u_max_nm
        ),
        ControllerSpec::TrajectorySwingUp(s) => format!(
            "trajectory swing-up ({feed}), iLQR plan {} s, TVLQR, u_max = {} N·m",
            s.horizon_s, s.u_max_nm
        ),
        ControllerSpec::Excitation(s) => format!(
            "excitation ({}) from hanging, {} N·m peak, {}–{} Hz",
            serde_json::to_value(s.signal)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default(),
            s.amplitude_nm,
            s.f_lo_hz,
            s.f_hi_hz
        ),
    }
}

/// The plot's title: `label`, the controller and the rig, and DIVERGED when it did.
pub fn plot_title(label: &str, cfg: &RunConfig, diverged: bool) -> String {
    let p = &cfg.params;
    let mut t = format!(
        "{label}: {} — l1 = {} m, l2 = {} m, m1 = {} kg, m2 = {} kg",
        describe_controller(&cfg.controller),
        p.l1,
        p.l2,
        p.m1,
        p.m2
    );
    if diverged {
        t.push_str(" — DIVERGED");
    }
    t
}

/// The readable form of a [`RunSummary`]: `heading`, then one aligned line per figure.
pub fn write_summary(
    w: &mut impl Write,
    heading: &str,
    cfg: &RunConfig,
    s: &RunSummary,
) -> std::io::Result<()> {
    let p = &cfg.params;
    writeln!(w, "{heading}")?;
    writeln!(
        w,
        "  pendulum      l1 = {} m, l2 = {} m, m1 = {} kg, m2 = {} kg, Ts = {} s, seed {}",
        p.l1, p.l2, p.m1, p.m2, cfg.loop_.ts, cfg.sensor.seed
    )?;
    let swing_up = matches!(
        cfg.controller,
        ControllerSpec::SwingUp(_) | ControllerSpec::TrajectorySwingUp(_)
    );
    if swing_up {
        let x0 = cfg.initial_state();
        writeln!(
            w,
            "  maneuver      swing-up from θ1 = {:.4} rad, θ2 = {:.4} rad to upright in {} s",
            x0[0], x0[2], cfg.maneuver.duration_s
        )?;
    } else if matches!(cfg.controller, ControllerSpec::Excitation(_)) {
        writeln!(
            w,
            "  maneuver      excitation from hanging for {} s",
            cfg.maneuver.duration_s
        )?;
    } else {
        writeln!(
            w,
            "  maneuver      θ1 from {:.4} rad to {:.4} rad in {} s",
            cfg.maneuver.initial[0], cfg.maneuver.final_state[0], cfg.maneuver.duration_s
        )?;
    }
    writeln!(
        w,
        "  steps         {} ({:.3} s simulated)",
        s.steps, s.duration_s
    )?;
    writeln!(w, "  max |u|       {:.4} N·m", s.max_abs_u)?;
    writeln!(w, "  rms u         {:.4} N·m", s.rms_u)?;
    if cfg.loop_.u_max.is_some() || swing_up {
        writeln!(w, "  saturated     {} steps", s.saturated_steps)?;
    }
    match (swing_up, s.settling_time_s) {
        (true, Some(t)) => writeln!(
            w,
            "  balanced from {t:.3} s (both angles within 1° of upright to the end)"
        )?,
        (true, None) => writeln!(w, "  balanced      no (did not end within 1° of upright)")?,
        (false, Some(t)) => writeln!(
            w,
            "  settling time {t:.3} s (θ1 within 1° of its final value from then on)"
        )?,
        (false, None) => writeln!(
            w,
            "  settling time never (θ1 did not stay within 1° of its final value)"
        )?,
    }
    writeln!(
        w,
        "  max |θ2 − π/2| {:.5} rad ({:.3}°)",
        s.max_theta2_dev,
        s.max_theta2_dev.to_degrees()
    )?;
    let x = s.final_state;
    writeln!(
        w,
        "  final state   θ1 = {:.5} rad ({:.3}°), ω1 = {:.2e} rad/s, θ2 = {:.5} rad, ω2 = {:.2e} rad/s",
        x[0],
        x[0].to_degrees(),
        x[1],
        x[2],
        x[3]
    )?;
    match (&s.diverged, &s.divergence) {
        (false, _) => writeln!(w, "  diverged      no")?,
        (true, Some(why)) => writeln!(w, "  diverged      YES: {why}")?,
        (true, None) => writeln!(w, "  diverged      YES")?,
    }
    Ok(())
}
