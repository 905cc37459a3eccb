//! `weaver-audit plot`: an SVG with publish latency against the deadline budget over time, and
//! every candidate's advantage per decision (chosen candidate highlighted).

use daemon::log::read::LogFile;
use daemon::log::DecisionRecord;
use plotters::prelude::*;

use super::AuditError;

fn plot_error<E: std::fmt::Debug>(e: E) -> AuditError {
    AuditError::Plot(format!("{e:?}"))
}

/// Renders the SVG document for `files` (width × height pixels).
pub fn render_svg(files: &[LogFile], size: (u32, u32)) -> Result<String, AuditError> {
    let records: Vec<&DecisionRecord> = files
        .iter()
        .flat_map(|f| f.decisions.iter().map(|d| &**d))
        .filter(|r| r.late == 0 && r.published_ns != 0)
        .collect();
    if records.is_empty() {
        return Err(AuditError::Plot("no published decisions to plot".into()));
    }
    let t0 = records.iter().map(|r| r.received_ns).min().unwrap_or(0);
    let secs = |ns: u64| ns.saturating_sub(t0) as f64 * 1e-9;
    let ms = |ns: u64| ns as f64 * 1e-6;
    // (time [s], latency [ms], budget = deadline − received [ms])
    let points: Vec<(f64, f64, f64)> = records
        .iter()
        .map(|r| {
            (
                secs(r.received_ns),
                ms(r.published_ns.saturating_sub(r.received_ns)),
                ms(r.deadline_ns.saturating_sub(r.received_ns)),
            )
        })
        .collect();
    let t_max = points.iter().map(|p| p.0).fold(0.0, f64::max).max(1e-3);
    let y_max = points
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
    let (a_min, a_max) = advantages
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.1), hi.max(p.1))
        });
    let (a_min, a_max) = if a_min.is_finite() {
        (a_min as f64, a_max as f64)
    } else {
        (-1.0, 1.0)
    };
    let pad = ((a_max - a_min) * 0.1).max(1e-6);

    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        let (top, bottom) = root.split_vertically(size.1 / 2);

        let mut chart = ChartBuilder::on(&top)
            .caption("publish latency vs deadline", ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(32)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..t_max, 0.0..y_max)
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc("time since first batch [s]")
            .y_desc("[ms]")
            .draw()
            .map_err(plot_error)?;
        chart
            .draw_series(LineSeries::new(points.iter().map(|p| (p.0, p.2)), &RED))
            .map_err(plot_error)?
            .label("deadline budget (deadline - received)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RED));
        chart
            .draw_series(LineSeries::new(points.iter().map(|p| (p.0, p.1)), &BLUE))
            .map_err(plot_error)?
            .label("publish latency (published - received)");
        chart
            .draw_series(
                points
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

        let n = records.len() as f64;
        let mut chart = ChartBuilder::on(&bottom)
            .caption(
                "advantage per candidate (chosen filled)",
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(32)
            .y_label_area_size(56)
            .build_cartesian_2d(-0.5..n - 0.5, (a_min - pad)..(a_max + pad))
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc("decision")
            .y_desc("advantage")
            .draw()
            .map_err(plot_error)?;
        chart
            .draw_series(
                advantages
                    .iter()
                    .filter(|p| !p.2)
                    .map(|p| Circle::new((p.0 as f64, p.1 as f64), 3, BLUE.stroke_width(1))),
            )
            .map_err(plot_error)?;
        chart
            .draw_series(
                advantages
                    .iter()
                    .filter(|p| p.2)
                    .map(|p| Circle::new((p.0 as f64, p.1 as f64), 4, GREEN.filled())),
            )
            .map_err(plot_error)?;
        root.present().map_err(plot_error)?;
    }
    Ok(svg)
}
