//! The run as a picture that reads like the paper's Figures 5 and 6: three stacked panels
//! against time — (a) θ1 with its reference, (b) θ2, (c) the torque u.
//!
//! Text is drawn with DejaVu Sans, carried in `assets/` (free licence, see
//! `assets/DejaVuSans-LICENSE.txt`) and registered with plotters at first use: no system fonts.

use std::path::Path;
use std::sync::OnceLock;

use anyhow::{anyhow, Context};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

use pendulab_protocol::Sample;

/// DejaVu Sans (Debian `fonts-dejavu-core`).
static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
/// The family name the drawing code asks for.
pub(crate) const FONT: &str = "sans-serif";
/// Image size (px): wide enough for 25 s of 1 kHz detail, tall enough for three panels.
pub const SIZE: (u32, u32) = (1200, 1100);
/// Length of a legend's line sample (px); the legend's sample column is 14 px wider.
const LEGEND_LINE_PX: i32 = 30;

/// What the plot needs of one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlotPoint {
    /// Step index k (keeps the decimated points in order).
    pub k: u64,
    /// Time (s).
    pub t: f64,
    /// θ1 (rad).
    pub theta1_rad: f64,
    /// Reference for θ1 (rad).
    pub r_theta1_rad: f64,
    /// θ2 (rad).
    pub theta2_rad: f64,
    /// Applied torque (N·m).
    pub torque_nm: f64,
}

impl From<&Sample> for PlotPoint {
    fn from(s: &Sample) -> Self {
        Self {
            k: s.k,
            t: s.t,
            theta1_rad: s.x[0],
            r_theta1_rad: s.r[0],
            theta2_rad: s.x[2],
            torque_nm: s.u,
        }
    }
}

/// Keeps a plot's worth of a run without holding every sample and without knowing its
/// length in advance (a run may stop early): samples fall into buckets of `bucket`
/// consecutive ones, and each bucket keeps its first sample and those of smallest and largest
/// u, so the torque's envelope (noise and peaks, including the run's max |u|) survives.
/// When more than `cap` points are kept, the bucket size doubles and the kept points are
/// merged pairwise, which keeps the same first/min/max per merged bucket.
#[derive(Debug)]
pub struct Decimator {
    /// Samples per bucket (a power of two).
    bucket: u64,
    /// Most points kept before the buckets double.
    cap: usize,
    /// Points kept so far with their sample ordinal, in time order.
    kept: Vec<(u64, PlotPoint)>,
    /// The open bucket: its index and its first, lowest-u and highest-u points.
    open: Option<(u64, [(u64, PlotPoint); 3])>,
    /// Ordinal of the next sample.
    next: u64,
    /// The latest sample, so the plot ends where the run ended.
    last: Option<(u64, PlotPoint)>,
}

impl Decimator {
    /// A decimator that keeps between about `cap / 2` and `cap` points of any long run.
    pub fn new(cap: usize) -> Self {
        Self {
            bucket: 1,
            cap: cap.max(6),
            kept: Vec::new(),
            open: None,
            next: 0,
            last: None,
        }
    }

    /// Samples per bucket now.
    pub fn bucket(&self) -> u64 {
        self.bucket
    }

    /// Offers one sample.
    pub fn push(&mut self, s: &Sample) {
        let t = (self.next, PlotPoint::from(s));
        self.next += 1;
        self.last = Some(t);
        let index = t.0 / self.bucket;
        if self.open.is_some_and(|(i, _)| i != index) {
            self.close_bucket();
        }
        match &mut self.open {
            None => self.open = Some((index, [t; 3])),
            Some((_, [_, lo, hi])) => {
                if t.1.torque_nm < lo.1.torque_nm {
                    *lo = t;
                }
                if t.1.torque_nm > hi.1.torque_nm {
                    *hi = t;
                }
            }
        }
    }

    fn close_bucket(&mut self) {
        if let Some((_, pts)) = self.open.take() {
            self.keep(pts);
            if self.kept.len() > self.cap {
                self.bucket *= 2;
                self.compact();
            }
        }
    }

    /// Appends first/min/max of a bucket in time order, without duplicates.
    fn keep(&mut self, mut pts: [(u64, PlotPoint); 3]) {
        pts.sort_by_key(|p| p.0);
        for p in pts {
            if self.kept.last().is_none_or(|q| q.0 < p.0) {
                self.kept.push(p);
            }
        }
    }

    /// Regroups the kept points into buckets of the current size.
    fn compact(&mut self) {
        let old = std::mem::take(&mut self.kept);
        let mut group: Option<(u64, [(u64, PlotPoint); 3])> = None;
        for t in old {
            let index = t.0 / self.bucket;
            match &mut group {
                Some((i, [_, lo, hi])) if *i == index => {
                    if t.1.torque_nm < lo.1.torque_nm {
                        *lo = t;
                    }
                    if t.1.torque_nm > hi.1.torque_nm {
                        *hi = t;
                    }
                }
                _ => {
                    if let Some((_, pts)) = group.take() {
                        self.keep(pts);
                    }
                    group = Some((index, [t; 3]));
                }
            }
        }
        if let Some((_, pts)) = group {
            self.keep(pts);
        }
    }

    /// The kept points, in time order, ending with the last sample.
    pub fn finish(mut self) -> Vec<PlotPoint> {
        self.close_bucket();
        // A bucket open while the size doubled may have left two entries in one new bucket.
        self.compact();
        if let Some(last) = self.last {
            if self.kept.last().is_none_or(|q| q.0 < last.0) {
                self.kept.push(last);
            }
        }
        self.kept.into_iter().map(|(_, p)| p).collect()
    }
}

/// Words around the curves: the figure's title and the torque limit to draw.
#[derive(Debug, Clone, Default)]
pub struct PlotLabels {
    /// Top line, e.g. the preset, controller and weights.
    pub title: String,
    /// The torque limit, drawn as ±u_max in panel (c) when set (N·m).
    pub u_max_nm: Option<f64>,
}

pub(crate) fn ensure_font() -> anyhow::Result<()> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            register_font(FONT, FontStyle::Normal, DEJAVU_SANS)
                .map_err(|_| "the bundled DejaVu Sans font did not load".to_string())
        })
        .clone()
        .map_err(|e| anyhow!(e))
}

/// A y range around the data, padded by 8 %, never empty.
pub(crate) fn y_range(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        return -1.0..1.0;
    }
    let span = (hi - lo).max(1e-6 * lo.abs().max(1.0)).max(1e-9);
    let pad = 0.08 * span;
    (lo - pad)..(hi + pad)
}

/// Tick label with as many decimals as the axis span needs.
pub(crate) fn tick_label(span: f64, min_decimals: usize) -> impl Fn(&f64) -> String {
    let decimals = if span <= 0.0 {
        3
    } else {
        (1.0 - span.log10().floor()).clamp(min_decimals as f64, 8.0) as usize
    };
    move |v: &f64| {
        let text = format!("{v:.decimals$}");
        // No "-0.0" where the axis crosses zero.
        match text.strip_prefix('-') {
            Some(rest) if rest.bytes().all(|c| c == b'0' || c == b'.') => rest.to_string(),
            _ => text,
        }
    }
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type Chart<'a, 'b> =
    ChartContext<'b, BitMapBackend<'a>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

pub(crate) fn draw_error<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing the plot: {e:?}")
}

/// One panel's frame: caption, axes, labels and grid.
fn panel<'a, 'b>(
    area: &'b Area<'a>,
    caption: &str,
    y_desc: &str,
    t_end: f64,
    y: std::ops::Range<f64>,
) -> anyhow::Result<Chart<'a, 'b>> {
    let span = y.end - y.start;
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FONT, 22))
        .margin_left(12)
        .margin_right(28)
        .margin_top(6)
        .margin_bottom(6)
        .x_label_area_size(48)
        .y_label_area_size(92)
        .build_cartesian_2d(0.0..t_end, y)
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .x_desc("time t (s)")
        .y_desc(y_desc)
        .x_labels(14)
        .y_labels(7)
        .y_label_formatter(&tick_label(span, 0))
        .x_label_formatter(&tick_label(t_end, 0))
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 18))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(205, 205, 205))
        .draw()
        .map_err(draw_error)?;
    Ok(chart)
}

/// A dashed line sample for a legend entry at `$at` (a macro: the composed element's type
/// is tied to the backend's lifetime).
macro_rules! dashed_sample {
    ($at:expr, $style:expr) => {
        EmptyElement::at($at)
            + PathElement::new([(0, 0), (12, 0)], $style)
            + PathElement::new([(18, 0), (LEGEND_LINE_PX, 0)], $style)
    };
}

fn legend<'a: 'b, 'b>(
    chart: &mut Chart<'a, 'b>,
    position: SeriesLabelPosition,
) -> anyhow::Result<()> {
    chart
        .configure_series_labels()
        .position(position)
        .label_font((FONT, 17))
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(150, 150, 150))
        .margin(12)
        .legend_area_size(LEGEND_LINE_PX + 14)
        .draw()
        .map_err(|e| anyhow!("drawing the legend: {e:?}"))
}

/// Renders the three panels as a PNG at `path` (the encoder picks PNG from the extension).
pub fn render(path: &Path, points: &[PlotPoint], labels: &PlotLabels) -> anyhow::Result<()> {
    ensure_font()?;
    let t_end = points.last().map_or(1.0, |p| p.t).max(1e-3);
    let blue = RGBColor(0, 90, 181);
    let red = RGBColor(220, 50, 32);
    let grey = RGBColor(110, 110, 110);
    let green = RGBColor(0, 128, 64);

    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(draw_error)?;
    let body = root
        .margin(8, 0, 0, 0)
        .titled(&labels.title, (FONT, 24))
        .map_err(draw_error)?;
    let panels = body.split_evenly((3, 1));

    // (a) θ1 and its reference.
    let y = y_range(points.iter().flat_map(|p| [p.theta1_rad, p.r_theta1_rad]));
    let mut a = panel(
        &panels[0],
        "(a) Link 1 angle θ₁ and its reference r₁",
        "θ₁ (rad)",
        t_end,
        y,
    )?;
    a.draw_series(LineSeries::new(
        points.iter().map(|p| (p.t, p.theta1_rad)),
        blue.stroke_width(2),
    ))
    .map_err(draw_error)?
    .label("θ₁ (plant)")
    .legend(move |(x, y)| {
        PathElement::new([(x, y), (x + LEGEND_LINE_PX, y)], blue.stroke_width(2))
    });
    a.draw_series(DashedLineSeries::new(
        points.iter().map(|p| (p.t, p.r_theta1_rad)),
        9,
        6,
        red.stroke_width(2),
    ))
    .map_err(draw_error)?
    .label("r₁ (reference, dashed)")
    .legend(move |(x, y)| dashed_sample!((x, y), red.stroke_width(2)));
    legend(&mut a, SeriesLabelPosition::UpperLeft)?;

    // (b) θ2, with the upright π/2 it is held at.
    let upright = std::f64::consts::FRAC_PI_2;
    let y = y_range(points.iter().map(|p| p.theta2_rad).chain([upright]));
    let mut b = panel(&panels[1], "(b) Link 2 angle θ₂", "θ₂ (rad)", t_end, y)?;
    b.draw_series(LineSeries::new(
        points.iter().map(|p| (p.t, p.theta2_rad)),
        blue.stroke_width(2),
    ))
    .map_err(draw_error)?
    .label("θ₂ (plant)")
    .legend(move |(x, y)| {
        PathElement::new([(x, y), (x + LEGEND_LINE_PX, y)], blue.stroke_width(2))
    });
    b.draw_series(DashedLineSeries::new(
        [(0.0, upright), (t_end, upright)],
        9,
        6,
        grey.stroke_width(1),
    ))
    .map_err(draw_error)?
    .label("π/2 (upright)")
    .legend(move |(x, y)| dashed_sample!((x, y), grey.stroke_width(1)));
    legend(&mut b, SeriesLabelPosition::UpperRight)?;

    // (c) the torque, with its peak marked (what a motor must deliver).
    let limit = labels.u_max_nm;
    let y = y_range(
        points
            .iter()
            .map(|p| p.torque_nm)
            .chain(limit.into_iter().flat_map(|u| [u, -u])),
    );
    let mut c = panel(
        &panels[2],
        "(c) Control torque u at joint O",
        "u (N·m)",
        t_end,
        y,
    )?;
    c.draw_series(LineSeries::new(
        points.iter().map(|p| (p.t, p.torque_nm)),
        green.stroke_width(1),
    ))
    .map_err(draw_error)?
    .label("u (applied)")
    .legend(move |(x, y)| {
        PathElement::new([(x, y), (x + LEGEND_LINE_PX, y)], green.stroke_width(2))
    });
    if let Some(peak) = points
        .iter()
        .max_by(|p, q| p.torque_nm.abs().total_cmp(&q.torque_nm.abs()))
    {
        c.draw_series([Circle::new(
            (peak.t, peak.torque_nm),
            6,
            red.stroke_width(2),
        )])
        .map_err(draw_error)?
        .label(format!(
            "max |u| = {:.4} N·m at t = {:.3} s",
            peak.torque_nm.abs(),
            peak.t
        ))
        .legend(move |(x, y)| Circle::new((x + LEGEND_LINE_PX / 2, y), 6, red.stroke_width(2)));
    }
    if let Some(u) = limit {
        for (i, level) in [u, -u].into_iter().enumerate() {
            let s = c
                .draw_series(DashedLineSeries::new(
                    [(0.0, level), (t_end, level)],
                    9,
                    6,
                    grey.stroke_width(1),
                ))
                .map_err(draw_error)?;
            if i == 0 {
                s.label(format!("±u_max = {u} N·m"))
                    .legend(move |(x, y)| dashed_sample!((x, y), grey.stroke_width(1)));
            }
        }
    }
    legend(&mut c, SeriesLabelPosition::UpperRight)?;

    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(k: u64, u: f64) -> Sample {
        Sample {
            k,
            t: k as f64 * 1e-3,
            x: [0.0; 4],
            x_hat: [0.0; 4],
            y: [0.0; 2],
            r: [0.0; 4],
            u,
        }
    }

    #[test]
    fn decimation_keeps_the_envelope_the_peak_and_the_end() {
        let n = 10_000;
        let u = |k: u64| {
            ((k as f64) * 0.37).sin() * (k as f64 / n as f64) + if k == 4321 { -5.0 } else { 0.0 }
        };
        let mut d = Decimator::new(300);
        for k in 0..n {
            d.push(&sample(k, u(k)));
        }
        let b = d.bucket();
        assert!(b > 1 && b.is_power_of_two(), "{b}");
        let kept = d.finish();
        assert!(kept.len() <= 301 && kept.len() > 100, "{}", kept.len());
        assert!(
            kept.windows(2).all(|w| w[0].k < w[1].k),
            "time order, no duplicates"
        );
        assert_eq!(kept.first().map(|p| p.k), Some(0));
        assert_eq!(kept.last().map(|p| p.k), Some(n - 1));
        let peak = kept.iter().map(|p| p.torque_nm.abs()).fold(0.0, f64::max);
        assert_eq!(peak, u(4321).abs());
        // Every bucket's extremes survive, exactly.
        for j in 0..n / b {
            let w = j * b..(j + 1) * b;
            let hi = w.clone().map(u).fold(f64::NEG_INFINITY, f64::max);
            let lo = w.clone().map(u).fold(f64::INFINITY, f64::min);
            let in_w: Vec<f64> = kept
                .iter()
                .filter(|p| w.contains(&p.k))
                .map(|p| p.torque_nm)
                .collect();
            assert!(in_w.len() <= 3, "bucket {j}: {in_w:?}");
            assert_eq!(
                in_w.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                hi,
                "bucket {j}"
            );
            assert_eq!(
                in_w.iter().copied().fold(f64::INFINITY, f64::min),
                lo,
                "bucket {j}"
            );
        }
    }

    #[test]
    fn short_runs_keep_everything() {
        let mut d = Decimator::new(300);
        for k in 0..109 {
            d.push(&sample(k, k as f64));
        }
        assert_eq!(d.bucket(), 1);
        assert_eq!(d.finish().len(), 109);
    }

    #[test]
    fn ranges_and_labels() {
        let r = y_range([1.0, 3.0].into_iter());
        assert!(r.start < 1.0 && r.end > 3.0);
        let flat = y_range([2.0, 2.0].into_iter());
        assert!(flat.end > flat.start);
        assert_eq!(y_range(std::iter::empty()), -1.0..1.0);
        assert_eq!(tick_label(2.0, 1)(&0.5), "0.5");
        assert_eq!(tick_label(0.04, 1)(&1.2345678), "1.235");
        assert_eq!(tick_label(25.0, 0)(&4.0), "4");
        assert_eq!(tick_label(2.0, 0)(&0.2), "0.2");
        assert_eq!(tick_label(2.0, 0)(&-1e-17), "0.0");
        assert_eq!(tick_label(2.0, 0)(&-0.5), "-0.5");
        assert_eq!(tick_label(20_000.0, 0)(&-5000.0), "-5000");
    }
}
