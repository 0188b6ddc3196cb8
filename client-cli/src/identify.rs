//! `pendulab identify`: a run's base parameters, here from a CSV file (pendulab's export
//! or RealAIGym's layout) or on a lab server from a recorded run; the fit as a table, the
//! parameter block to apply, and optionally a plot of predicted versus measured torque.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context};
use clap::Args;
use plotters::prelude::*;
use serde_json::json;

use pendulab_control::identify::{identify, IdentifyError, Trajectory};
use pendulab_protocol::identify::{Identification, IdentifyJob, IdentifyOptions};
use pendulab_protocol::{PendulumParams, Validate};

use crate::offline::plot::{draw_error, ensure_font, y_range, FONT};
use crate::remote::args::ServerArgs;
use crate::remote::client::{seg, Remote};
use crate::CliError;

/// `pendulab identify`.
#[derive(Debug, Args)]
pub struct IdentifyArgs {
    /// A CSV file (pendulab's export or RealAIGym's trajectory layout), fitted here; or a
    /// recorded run's id, fitted on the lab server (--server).
    #[arg(value_name = "RUN|FILE.csv")]
    pub target: String,
    /// The prior (design model) a file is fitted from, as a JSON parameter object
    /// [default: Table 1's parameters]. A run on a server uses its own `params`.
    #[arg(long, value_name = "FILE.json")]
    pub prior: Option<PathBuf>,
    /// Set one prior parameter (repeatable), e.g. `--set gr=6 --set l1=0.2`.
    #[arg(long = "set", value_name = "NAME=VALUE")]
    pub set: Vec<String>,
    /// Half-width of the differentiation window (s).
    #[arg(long, value_name = "S")]
    pub half_window: Option<f64>,
    /// The measurements' delay behind the torque (s) [default: the best of a 0–10 ms scan].
    #[arg(long, value_name = "S")]
    pub delay: Option<f64>,
    /// Draw predicted versus measured torque here (PNG).
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// Print the whole result as JSON.
    #[arg(long)]
    pub json: bool,
}

fn options(a: &IdentifyArgs) -> Result<IdentifyOptions, CliError> {
    let mut o = IdentifyOptions::default();
    if let Some(h) = a.half_window {
        o.half_window_s = h;
    }
    o.delay_s = a.delay;
    o.validate().map_err(CliError::usage)?;
    Ok(o)
}

fn prior(a: &IdentifyArgs) -> Result<PendulumParams, CliError> {
    let mut p = match &a.prior {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| CliError::usage(format!("{}: {e}", path.display())))?;
            serde_json::from_str::<PendulumParams>(&text)
                .map_err(|e| CliError::usage(format!("{}: {e}", path.display())))?
        }
        None => PendulumParams::default(),
    };
    for s in &a.set {
        let (name, value) = s
            .split_once('=')
            .ok_or_else(|| CliError::usage(format!("--set {s}: expected NAME=VALUE")))?;
        let v: f64 = value
            .trim()
            .parse()
            .map_err(|_| CliError::usage(format!("--set {s}: '{value}' is not a number")))?;
        p.set(name.trim(), v)
            .map_err(|e| CliError::usage(format!("--set {s}: {e}")))?;
    }
    p.validate()?;
    Ok(p)
}

/// Runs `pendulab identify`.
pub fn run(a: &IdentifyArgs, server: &ServerArgs, out: &mut impl Write) -> Result<(), CliError> {
    let opts = options(a)?;
    let path = Path::new(&a.target);
    let fit = if path.is_file() || a.target.ends_with(".csv") {
        offline(a, path, &opts)?
    } else {
        remote(a, server, &opts)?
    };
    if let Some(p) = &a.plot {
        plot(p, &fit).map_err(CliError::Failed)?;
    }
    if a.json {
        writeln!(
            out,
            "{}",
            serde_json::to_string_pretty(&fit).map_err(anyhow::Error::from)?
        )
        .map_err(anyhow::Error::from)?;
        return Ok(());
    }
    print(&fit, out).map_err(anyhow::Error::from)?;
    Ok(())
}

fn offline(
    a: &IdentifyArgs,
    path: &Path,
    opts: &IdentifyOptions,
) -> Result<Identification, CliError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| CliError::usage(format!("{}: {e}", path.display())))?;
    let rec = pendulab_protocol::trajectory::parse_csv(&text)
        .map_err(|e| CliError::usage(format!("{}: {e}", path.display())))?;
    let prior = prior(a)?;
    let traj = Trajectory {
        t: &rec.t,
        theta1: &rec.theta1,
        theta2: &rec.theta2,
        u1: &rec.u1,
        u2: rec.u2.as_deref(),
    };
    identify(&traj, &prior, opts, &mut |_| true).map_err(|e| match e {
        IdentifyError::Invalid(m) => CliError::usage(format!("{}: {m}", path.display())),
        other => CliError::RunFailed(format!("{}: {other}", path.display())),
    })
}

fn remote(
    a: &IdentifyArgs,
    server: &ServerArgs,
    opts: &IdentifyOptions,
) -> Result<Identification, CliError> {
    if a.prior.is_some() || !a.set.is_empty() {
        return Err(CliError::usage(
            "--prior and --set apply to a file; a run on a server is fitted from its own params",
        ));
    }
    let remote = Remote::new(server)?;
    let body = serde_json::to_value(opts).map_err(anyhow::Error::from)?;
    let reply = remote.post_long(
        &format!("/runs/{}/identify?wait=true", seg(&a.target)),
        &body,
    )?;
    let job: IdentifyJob = reply.parse("identification job")?;
    job.result
        .ok_or_else(|| CliError::RunFailed(job.error.unwrap_or_else(|| format!("{:?}", job.state))))
}

fn print(fit: &Identification, out: &mut impl Write) -> std::io::Result<()> {
    writeln!(
        out,
        "{:<11} {:>13} {:>13} {:>11}  status",
        "parameter", "prior", "estimate", "std err"
    )?;
    for b in &fit.base {
        let se = b.std_err.map_or("—".to_string(), |s| format!("{s:.3e}"));
        let status = match &b.reason {
            None => "identified".to_string(),
            Some(r) => format!("held at prior: {r}"),
        };
        writeln!(
            out,
            "{:<11} {:>13.6e} {:>13.6e} {:>11}  {status}",
            b.name, b.prior, b.value, se
        )?;
    }
    writeln!(
        out,
        "condition number {:.1}; RMS torque residual {:.4} N·m at O (of {:.4}), {:.4} N·m at A; delay {:.1} ms; {} rows",
        fit.condition_number,
        fit.rms_residual_nm[0],
        fit.rms_torque_nm[0],
        fit.rms_residual_nm[1],
        fit.delay_s * 1e3,
        fit.rows
    )?;
    writeln!(out, "held at the prior: {}", fit.held_at_prior.join(", "))?;
    writeln!(
        out,
        "params (PUT /api/v1/sessions/ID/params): {}",
        json!(fit.params)
    )
}

/// A plotted series: (t, value) points.
type Curve = Vec<(f64, f64)>;

/// Two panels: the torque at O and at A, measured (filtered) and the identified model's.
fn plot(path: &Path, fit: &Identification) -> anyhow::Result<()> {
    ensure_font()?;
    let s = &fit.series;
    let (t0, t1) = match (s.first(), s.last()) {
        (Some(a), Some(b)) => (a.t, b.t.max(a.t + 1e-3)),
        _ => return Err(anyhow!("no fit series to plot")),
    };
    let root = BitMapBackend::new(path, (1200, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_error)?;
    let panels = root.split_evenly((2, 1));
    let blue = RGBColor(0, 90, 181);
    let red = RGBColor(220, 50, 32);
    for (i, area) in panels.iter().enumerate() {
        let (meas, pred): (Curve, Curve) = s
            .iter()
            .map(|p| {
                if i == 0 {
                    ((p.t, p.u1), (p.t, p.u1_fit))
                } else {
                    ((p.t, p.u2), (p.t, p.u2_fit))
                }
            })
            .unzip();
        let y = y_range(meas.iter().chain(&pred).map(|p| p.1));
        let caption = format!(
            "Torque at {}: measured and identified model (RMS residual {:.4} N·m)",
            if i == 0 { "O" } else { "A" },
            fit.rms_residual_nm[i]
        );
        let mut chart = ChartBuilder::on(area)
            .caption(caption, (FONT, 20))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(t0..t1, y)
            .map_err(draw_error)?;
        chart
            .configure_mesh()
            .x_desc("time t (s)")
            .y_desc("torque (N·m)")
            .label_style((FONT, 14))
            .draw()
            .map_err(draw_error)?;
        chart
            .draw_series(LineSeries::new(meas, blue.stroke_width(2)))
            .map_err(draw_error)?
            .label("measured")
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], blue.stroke_width(2)));
        chart
            .draw_series(LineSeries::new(pred, red.stroke_width(1)))
            .map_err(draw_error)?
            .label("identified model")
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], red.stroke_width(2)));
        chart
            .configure_series_labels()
            .label_font((FONT, 15))
            .background_style(WHITE.mix(0.9))
            .border_style(RGBColor(150, 150, 150))
            .draw()
            .map_err(draw_error)?;
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
