//! A study's points as pictures: a heatmap of one metric over two axes (cells whose every
//! point is infeasible are crossed out) and a line plot of it against one axis (one line per
//! value of a second axis). Other axes and the seeds are aggregated (`mean`, `max`, `min`).

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail};
use plotters::prelude::*;
use serde::Deserialize;

use pendulab_protocol::study::{AxisValue, PointResult, StudyRequest};

use crate::offline::metric::{metric_of, Agg, Metric};
use crate::offline::plot::{draw_error, ensure_font, tick_label, y_range, FONT};
use crate::output::PendingFile;

/// Which picture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlotKind {
    /// Metric colour over axes `x` × `y`.
    Heatmap,
    /// Metric against axis `x`, one line per value of axis `series`.
    Line,
}

/// One plot of a study file's `[[output.plot]]` (or of `--heatmap` / `--line`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlotSpec {
    /// Heatmap or line.
    pub kind: PlotKind,
    /// The PNG to write (relative to the study file).
    pub file: PathBuf,
    /// What is plotted.
    #[serde(default = "default_metric")]
    pub metric: Metric,
    /// How points that share the plotted coordinates are combined.
    #[serde(default = "default_agg")]
    pub agg: Agg,
    /// The axis along x (index into `axes`), default 0.
    #[serde(default)]
    pub x: usize,
    /// Heatmap: the axis along y; line: the axis whose values are separate lines (default 1
    /// when the study has it).
    #[serde(default)]
    pub y: Option<usize>,
    /// The title (default: the metric and the axes).
    #[serde(default)]
    pub title: Option<String>,
}

fn default_metric() -> Metric {
    Metric::Torque
}
fn default_agg() -> Agg {
    Agg::Mean
}

impl PlotSpec {
    /// A plot with the default axes and title.
    pub fn new(kind: PlotKind, file: PathBuf, metric: Metric, agg: Agg) -> Self {
        PlotSpec {
            kind,
            file,
            metric,
            agg,
            x: 0,
            y: None,
            title: None,
        }
    }

    fn second(&self, req: &StudyRequest) -> Option<usize> {
        self.y
            .or((req.axes.len() > 1).then_some(if self.x == 1 { 0 } else { 1 }))
    }
}

/// Checks a plot against the study before any work: its axes exist (a heatmap needs two).
pub fn check(p: &PlotSpec, req: &StudyRequest) -> anyhow::Result<()> {
    let n = req.axes.len();
    if p.x >= n {
        bail!(
            "plot {}: x = {} but the study has {n} axes",
            p.file.display(),
            p.x
        );
    }
    match (p.kind, p.second(req)) {
        (PlotKind::Heatmap, None) => {
            bail!("plot {}: a heatmap needs two axes", p.file.display())
        }
        (_, Some(y)) if y >= n || y == p.x => {
            bail!(
                "plot {}: y = {y} is not another axis of the study",
                p.file.display()
            )
        }
        _ => Ok(()),
    }
}

/// The metric's name and unit for an axis label.
fn metric_label(m: Metric) -> &'static str {
    match m {
        Metric::Torque => "required torque (N·m)",
        Metric::MaxAbsU => "max |u| (N·m)",
        Metric::RmsU => "RMS u (N·m)",
        Metric::Cond => "controllability condition number",
        Metric::Success => "success fraction",
        Metric::Diverged => "diverged fraction",
        Metric::Settling => "θ1 settling time (s)",
        Metric::AbsWork => "∫|u ω1| dt (J)",
    }
}

fn axis_name(req: &StudyRequest, i: usize) -> String {
    req.axes[i].param.map_or("axis", |p| p.name()).to_string()
}

/// A grid of aggregated values: `cells[i][j]` for x index i and y index j (j = 0 without a
/// second axis); `None` when no point of the cell has the metric.
struct Grid {
    xs: Vec<AxisValue>,
    ys: Vec<AxisValue>,
    cells: Vec<Vec<Option<f64>>>,
}

fn grid(p: &PlotSpec, req: &StudyRequest, results: &[PointResult]) -> Grid {
    let xs = req.axes[p.x].values();
    let second = p.second(req);
    let ys = second.map_or_else(|| vec![AxisValue::Number(0.0)], |y| req.axes[y].values());
    let mut acc: Vec<Vec<Vec<f64>>> = vec![vec![Vec::new(); ys.len()]; xs.len()];
    for r in results {
        let (Some(xv), yv) = (r.coords.get(p.x), second.and_then(|y| r.coords.get(y))) else {
            continue;
        };
        let Some(i) = xs.iter().position(|v| v == xv) else {
            continue;
        };
        let j = match yv {
            Some(v) => ys.iter().position(|w| w == v).unwrap_or(0),
            None => 0,
        };
        if let Some(v) = metric_of(p.metric, r) {
            acc[i][j].push(v);
        }
    }
    let cells = acc
        .into_iter()
        .map(|col| {
            col.into_iter()
                .map(|v| {
                    if v.is_empty() {
                        return None;
                    }
                    Some(match p.agg {
                        Agg::Mean => v.iter().sum::<f64>() / v.len() as f64,
                        Agg::Max => v.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
                        Agg::Min => v.iter().cloned().fold(f64::INFINITY, f64::min),
                    })
                })
                .collect()
        })
        .collect();
    Grid { xs, ys, cells }
}

/// Viridis, five stops, interpolated: t in [0, 1].
fn viridis(t: f64) -> RGBColor {
    const STOPS: [(f64, f64, f64); 5] = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * 4.0;
    let i = (x.floor() as usize).min(3);
    let f = x - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let mix = |p: f64, q: f64| (p + (q - p) * f).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Draws `p` as a PNG (written to a temporary file, renamed when complete).
pub fn render(p: &PlotSpec, req: &StudyRequest, results: &[PointResult]) -> anyhow::Result<()> {
    ensure_font()?;
    let (file, _) = PendingFile::create(&p.file)?;
    match p.kind {
        PlotKind::Heatmap => heatmap(p, req, results, file.tmp_path())?,
        PlotKind::Line => line(p, req, results, file.tmp_path())?,
    }
    file.commit()
}

fn agg_name(a: Agg) -> &'static str {
    match a {
        Agg::Mean => "mean",
        Agg::Max => "max",
        Agg::Min => "min",
    }
}

fn heatmap(
    p: &PlotSpec,
    req: &StudyRequest,
    results: &[PointResult],
    path: &Path,
) -> anyhow::Result<()> {
    let g = grid(p, req, results);
    let y_axis = p
        .second(req)
        .ok_or_else(|| anyhow!("a heatmap needs two axes"))?;
    let (nx, ny) = (g.xs.len(), g.ys.len());
    let vals: Vec<f64> = g.cells.iter().flatten().flatten().cloned().collect();
    let lo = vals.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = vals.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo.is_finite() {
        (lo, hi.max(lo + 1e-12))
    } else {
        (0.0, 1.0)
    };
    let title = p.title.clone().unwrap_or_else(|| {
        format!(
            "{} ({}) over {} × {}; ✕ = no feasible point",
            metric_label(p.metric),
            agg_name(p.agg),
            axis_name(req, p.x),
            axis_name(req, y_axis)
        )
    });
    let root = BitMapBackend::new(path, (1100, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_error)?;
    let (main, bar) = root.split_horizontally(940);
    let every = |n: usize| n.div_ceil(12).max(1);
    let (ex, ey) = (every(nx), every(ny));
    let xl = |i: usize| g.xs.get(i).map(AxisValue::cell).unwrap_or_default();
    let yl = |j: usize| g.ys.get(j).map(AxisValue::cell).unwrap_or_default();
    let mut chart = ChartBuilder::on(&main)
        .caption(&title, (FONT, 20))
        .margin(16)
        .x_label_area_size(50)
        .y_label_area_size(90)
        .build_cartesian_2d(0.0..nx as f64, 0.0..ny as f64)
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(axis_name(req, p.x))
        .y_desc(axis_name(req, y_axis))
        .x_labels(nx.min(40) * 2 + 1)
        .y_labels(ny.min(40) * 2 + 1)
        .x_label_formatter(&|v: &f64| centre_label(*v, ex, &xl))
        .y_label_formatter(&|v: &f64| centre_label(*v, ey, &yl))
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 18))
        .draw()
        .map_err(draw_error)?;
    for (i, col) in g.cells.iter().enumerate() {
        for (j, v) in col.iter().enumerate() {
            let (x0, y0) = (i as f64, j as f64);
            let colour = match v {
                Some(v) => viridis((v - lo) / (hi - lo)),
                None => RGBColor(200, 200, 200),
            };
            chart
                .draw_series([Rectangle::new(
                    [(x0, y0), (x0 + 1.0, y0 + 1.0)],
                    colour.filled(),
                )])
                .map_err(draw_error)?;
            if v.is_none() {
                let s = ShapeStyle::from(&BLACK).stroke_width(2);
                chart
                    .draw_series([
                        PathElement::new([(x0 + 0.2, y0 + 0.2), (x0 + 0.8, y0 + 0.8)], s),
                        PathElement::new([(x0 + 0.2, y0 + 0.8), (x0 + 0.8, y0 + 0.2)], s),
                    ])
                    .map_err(draw_error)?;
            }
        }
    }
    // The colour bar.
    let mut cb = ChartBuilder::on(&bar)
        .margin_top(60)
        .margin_bottom(66)
        .margin_right(10)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..1.0, lo..hi)
        .map_err(draw_error)?;
    cb.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_labels(8)
        .y_label_formatter(&tick_label(hi - lo, 0))
        .label_style((FONT, 14))
        .draw()
        .map_err(draw_error)?;
    let steps = 100;
    for k in 0..steps {
        let a = lo + (hi - lo) * k as f64 / steps as f64;
        let b = lo + (hi - lo) * (k + 1) as f64 / steps as f64;
        cb.draw_series([Rectangle::new(
            [(0.0, a), (1.0, b)],
            viridis(k as f64 / (steps - 1) as f64).filled(),
        )])
        .map_err(draw_error)?;
    }
    root.present().map_err(draw_error)
}

/// The label of a tick at a cell's centre (every `every`-th cell), empty elsewhere.
fn centre_label(v: f64, every: usize, label: &dyn Fn(usize) -> String) -> String {
    let c = v - 0.5;
    if c < 0.0 || (c - c.round()).abs() > 1e-6 {
        return String::new();
    }
    let i = c.round() as usize;
    if i.is_multiple_of(every) {
        label(i)
    } else {
        String::new()
    }
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 90, 181),
    RGBColor(220, 50, 32),
    RGBColor(0, 128, 64),
    RGBColor(230, 140, 0),
    RGBColor(120, 60, 170),
    RGBColor(0, 160, 200),
    RGBColor(120, 120, 120),
    RGBColor(170, 110, 60),
];

fn line(
    p: &PlotSpec,
    req: &StudyRequest,
    results: &[PointResult],
    path: &Path,
) -> anyhow::Result<()> {
    let g = grid(p, req, results);
    let second = p.second(req);
    let x_of = |i: usize| g.xs[i].number().unwrap_or(i as f64);
    let x_lo = (0..g.xs.len()).map(x_of).fold(f64::INFINITY, f64::min);
    let x_hi = (0..g.xs.len()).map(x_of).fold(f64::NEG_INFINITY, f64::max);
    let x_span = (x_hi - x_lo).max(1e-9);
    let x_range = (x_lo - 0.03 * x_span)..(x_hi + 0.03 * x_span);
    let y = y_range(g.cells.iter().flatten().flatten().cloned());
    let y_span = y.end - y.start;
    let title = p.title.clone().unwrap_or_else(|| {
        format!(
            "{} ({}) against {}{}; ✕ = no feasible point",
            metric_label(p.metric),
            agg_name(p.agg),
            axis_name(req, p.x),
            second.map_or(String::new(), |s| format!(
                ", one line per {}",
                axis_name(req, s)
            ))
        )
    });
    let root = BitMapBackend::new(path, (1100, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_error)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(&title, (FONT, 20))
        .margin(16)
        .x_label_area_size(50)
        .y_label_area_size(90)
        .build_cartesian_2d(x_range, y.clone())
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .x_desc(axis_name(req, p.x))
        .y_desc(metric_label(p.metric))
        .x_labels(12)
        .y_labels(8)
        .x_label_formatter(&tick_label(x_span, 0))
        .y_label_formatter(&tick_label(y_span, 0))
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 18))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(205, 205, 205))
        .draw()
        .map_err(draw_error)?;
    for (j, yv) in g.ys.iter().enumerate() {
        let colour = PALETTE[j % PALETTE.len()];
        let pts: Vec<(f64, f64)> = (0..g.xs.len())
            .filter_map(|i| g.cells[i][j].map(|v| (x_of(i), v)))
            .collect();
        let label = match second {
            Some(s) => format!("{} = {}", axis_name(req, s), yv.cell()),
            None => metric_label(p.metric).to_string(),
        };
        chart
            .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))
            .map_err(draw_error)?
            .label(label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], colour.stroke_width(3)));
        chart
            .draw_series(
                pts.iter()
                    .map(|&(x, v)| Circle::new((x, v), 3, colour.filled())),
            )
            .map_err(draw_error)?;
        // Infeasible x: a cross on the bottom edge.
        let bottom = y.start + 0.03 * y_span;
        chart
            .draw_series(
                (0..g.xs.len())
                    .filter(|&i| g.cells[i][j].is_none())
                    .map(|i| Cross::new((x_of(i), bottom), 6, colour.stroke_width(2))),
            )
            .map_err(draw_error)?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font((FONT, 16))
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(150, 150, 150))
        .draw()
        .map_err(|e| anyhow!("drawing the legend: {e:?}"))?;
    root.present().map_err(draw_error)
}
