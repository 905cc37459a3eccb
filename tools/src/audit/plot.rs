//! `weaver-audit plot` (SVG or PNG) and the report's charts: publish latency against the
//! deadline budget over time, every candidate's advantage per decision (chosen highlighted), and
//! the fallbacks over time. One drawing code path for every backend.

use std::collections::BTreeMap;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::digest::{DecisionDigest, DigestedLog};

use super::pixel_text::PixelTextBackend;
use super::AuditError;

fn plot_error<E: std::fmt::Debug>(e: E) -> AuditError {
    AuditError::Plot(format!("{e:?}"))
}

/// Output format of [`render`], chosen by the file extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageFormat {
    Svg,
    Png,
}

impl ImageFormat {
    /// `.svg` / `.png` (case-insensitive); anything else is an error naming the extension.
    pub fn from_path(path: &std::path::Path) -> Result<Self, AuditError> {
        match path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .as_deref()
        {
            Some("svg") => Ok(Self::Svg),
            Some("png") => Ok(Self::Png),
            other => Err(AuditError::Plot(format!(
                "unsupported image type {:?}: use a .svg or .png file name",
                other.unwrap_or("")
            ))),
        }
    }
}

/// The plotted series of the published decisions of some log files.
pub struct PlotData {
    /// (time since the first batch [s], publish latency [ms], budget = deadline − received [ms])
    latency: Vec<(f64, f64, f64)>,
    t_max_s: f64,
    y_max_ms: f64,
    /// (decision index, advantage, chosen)
    advantages: Vec<(usize, f32, bool)>,
    advantage_range: (f64, f64),
    decisions: usize,
    /// Per fallback reason: cumulative count over time [(s, count)].
    fallbacks: BTreeMap<&'static str, Vec<(f64, u64)>>,
}

impl PlotData {
    /// Collects the series; an error when nothing was published.
    pub fn from_logs(logs: &[DigestedLog]) -> Result<Self, AuditError> {
        let records: Vec<&DecisionDigest> = DigestedLog::all(logs)
            .filter(|r| r.is_published())
            .collect();
        if records.is_empty() {
            return Err(AuditError::Plot("no published decisions to plot".into()));
        }
        let t0 = records.iter().map(|r| r.received_ns).min().unwrap_or(0);
        let secs = |ns: u64| ns.saturating_sub(t0) as f64 * 1e-9;
        let ms = |ns: u64| ns as f64 * 1e-6;
        let latency: Vec<(f64, f64, f64)> = records
            .iter()
            .map(|r| {
                (
                    secs(r.received_ns),
                    ms(r.published_ns.saturating_sub(r.received_ns)),
                    ms(r.deadline_ns.saturating_sub(r.received_ns)),
                )
            })
            .collect();
        let t_max_s = latency.iter().map(|p| p.0).fold(0.0, f64::max).max(1e-3);
        let y_max_ms = latency
            .iter()
            .map(|p| p.1.max(p.2))
            .fold(0.0, f64::max)
            .max(1e-3)
            * 1.1;
        let advantages: Vec<(usize, f32, bool)> = records
            .iter()
            .enumerate()
            .flat_map(|(i, r)| {
                r.advantages()
                    .iter()
                    .enumerate()
                    .map(move |(c, &a)| (i, a, c == r.chosen_index as usize))
            })
            .filter(|(_, a, _)| a.is_finite())
            .collect();
        let (lo, hi) = advantages
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p.1), hi.max(p.1))
            });
        let advantage_range = if lo.is_finite() {
            (lo as f64, hi as f64)
        } else {
            (-1.0, 1.0)
        };
        let mut fallbacks: BTreeMap<&'static str, Vec<(f64, u64)>> = BTreeMap::new();
        let mut by_time = records.clone();
        by_time.sort_by_key(|r| r.received_ns);
        for r in by_time {
            let name = match r.reason() {
                Some(reason) if reason.is_model_choice() => continue,
                Some(reason) => reason.name(),
                None => "unknown",
            };
            let series = fallbacks.entry(name).or_default();
            let count = series.last().map_or(0, |p| p.1) + 1;
            series.push((secs(r.received_ns), count));
        }
        Ok(Self {
            latency,
            t_max_s,
            y_max_ms,
            advantages,
            advantage_range,
            decisions: records.len(),
            fallbacks,
        })
    }

    /// Published decisions plotted.
    pub fn decisions(&self) -> usize {
        self.decisions
    }

    /// Fallback decisions per reason name.
    pub fn fallback_counts(&self) -> BTreeMap<&'static str, u64> {
        self.fallbacks
            .iter()
            .map(|(k, v)| (*k, v.last().map_or(0, |p| p.1)))
            .collect()
    }
}

fn latency_chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    d: &PlotData,
) -> Result<(), AuditError> {
    let mut chart = ChartBuilder::on(area)
        .caption("publish latency vs deadline", ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..d.t_max_s, 0.0..d.y_max_ms)
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_desc("time since first batch [s]")
        .y_desc("[ms] (latency = published - received, budget = deadline - received)")
        .draw()
        .map_err(plot_error)?;
    chart
        .draw_series(LineSeries::new(d.latency.iter().map(|p| (p.0, p.2)), &RED))
        .map_err(plot_error)?
        .label("deadline budget")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RED));
    chart
        .draw_series(LineSeries::new(d.latency.iter().map(|p| (p.0, p.1)), &BLUE))
        .map_err(plot_error)?
        .label("publish latency")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLUE));
    chart
        .draw_series(
            d.latency
                .iter()
                .filter(|p| p.1 > p.2)
                .map(|p| Cross::new((p.0, p.1), 5, RED.stroke_width(2))),
        )
        .map_err(plot_error)?;
    chart
        .configure_series_labels()
        .border_style(BLACK)
        .background_style(WHITE.mix(0.8))
        .draw()
        .map_err(plot_error)?;
    Ok(())
}

fn advantage_chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    d: &PlotData,
) -> Result<(), AuditError> {
    let (lo, hi) = d.advantage_range;
    let pad = ((hi - lo) * 0.1).max(1e-6);
    let n = d.decisions as f64;
    let mut chart = ChartBuilder::on(area)
        .caption(
            "advantage per candidate (chosen filled)",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(56)
        .build_cartesian_2d(-0.5..n - 0.5, (lo - pad)..(hi + pad))
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_desc("decision")
        .y_desc("advantage")
        .draw()
        .map_err(plot_error)?;
    chart
        .draw_series(
            d.advantages
                .iter()
                .filter(|p| !p.2)
                .map(|p| Circle::new((p.0 as f64, p.1 as f64), 3, BLUE.stroke_width(1))),
        )
        .map_err(plot_error)?;
    chart
        .draw_series(
            d.advantages
                .iter()
                .filter(|p| p.2)
                .map(|p| Circle::new((p.0 as f64, p.1 as f64), 4, GREEN.filled())),
        )
        .map_err(plot_error)?;
    Ok(())
}

fn fallback_chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    d: &PlotData,
) -> Result<(), AuditError> {
    let total: u64 = d.fallback_counts().values().sum();
    let caption = if total == 0 {
        "fallbacks over time (none)".to_string()
    } else {
        format!("fallbacks over time ({total}, cumulative per reason)")
    };
    let y_max = d
        .fallback_counts()
        .values()
        .copied()
        .max()
        .unwrap_or(0)
        .max(1) as f64
        * 1.1;
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..d.t_max_s, 0.0..y_max)
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_desc("time since first batch [s]")
        .y_desc("fallbacks")
        .draw()
        .map_err(plot_error)?;
    for (i, (name, series)) in d.fallbacks.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        // A step line: the count holds until the next fallback of this reason, then to the end.
        let mut steps = vec![(0.0, 0.0)];
        for &(t, n) in series {
            steps.push((t, (n - 1) as f64));
            steps.push((t, n as f64));
        }
        steps.push((d.t_max_s, series.last().map_or(0, |p| p.1) as f64));
        chart
            .draw_series(LineSeries::new(steps, color.stroke_width(2)))
            .map_err(plot_error)?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
    }
    if total > 0 {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .draw()
            .map_err(plot_error)?;
    }
    Ok(())
}

/// One chart of the report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Chart {
    Latency,
    Advantages,
    Fallbacks,
}

fn draw_chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    d: &PlotData,
    chart: Chart,
) -> Result<(), AuditError> {
    match chart {
        Chart::Latency => latency_chart(area, d),
        Chart::Advantages => advantage_chart(area, d),
        Chart::Fallbacks => fallback_chart(area, d),
    }
}

/// The `plot` page: latency on top, advantages below.
fn draw_page<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    d: &PlotData,
    height: u32,
) -> Result<(), AuditError> {
    root.fill(&WHITE).map_err(plot_error)?;
    let (top, bottom) = root.split_vertically(height / 2);
    latency_chart(&top, d)?;
    advantage_chart(&bottom, d)?;
    root.present().map_err(plot_error)
}

/// Renders the `plot` SVG document for `files` (width × height pixels).
pub fn render_svg(files: &[DigestedLog], size: (u32, u32)) -> Result<String, AuditError> {
    let d = PlotData::from_logs(files)?;
    let mut svg = String::new();
    draw_page(
        SVGBackend::with_string(&mut svg, size).into_drawing_area(),
        &d,
        size.1,
    )?;
    Ok(svg)
}

/// Renders the `plot` page as a PNG file's bytes (RGB, width × height pixels).
pub fn render_png(files: &[DigestedLog], size: (u32, u32)) -> Result<Vec<u8>, AuditError> {
    let d = PlotData::from_logs(files)?;
    if size.0 == 0 || size.1 == 0 || size.0 > 16_384 || size.1 > 16_384 {
        return Err(AuditError::Plot(format!(
            "PNG size {}x{} must be 1..=16384 per side",
            size.0, size.1
        )));
    }
    let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
    draw_page(
        PixelTextBackend::with_buffer(&mut rgb, size).into_drawing_area(),
        &d,
        size.1,
    )?;
    encode_png(&rgb, size)
}

/// `rgb` (8-bit RGB rows) as PNG bytes.
fn encode_png(rgb: &[u8], (width, height): (u32, u32)) -> Result<Vec<u8>, AuditError> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(plot_error)?;
    writer.write_image_data(rgb).map_err(plot_error)?;
    writer.finish().map_err(plot_error)?;
    Ok(out)
}

/// The `plot` output for `files` in `format`: SVG text or PNG bytes.
pub fn render(
    files: &[DigestedLog],
    size: (u32, u32),
    format: ImageFormat,
) -> Result<Vec<u8>, AuditError> {
    match format {
        ImageFormat::Svg => render_svg(files, size).map(String::into_bytes),
        ImageFormat::Png => render_png(files, size),
    }
}

/// One chart as a standalone SVG document (the HTML report inlines these).
pub fn chart_svg(d: &PlotData, chart: Chart, size: (u32, u32)) -> Result<String, AuditError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        draw_chart(&root, d, chart)?;
        root.present().map_err(plot_error)?;
    }
    Ok(svg)
}
