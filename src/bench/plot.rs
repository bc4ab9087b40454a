//! SVG plots of the rows (plotters' SVG backend: text is written as SVG
//! `<text>`, so no system font is read).
//!
//! Points are numbered by configuration, the same numbers in every plot of a
//! scene, with the key beside the chart: full names at every point would
//! overlap where configurations crowd together.

use std::path::Path;

use plotters::prelude::*;

use super::BenchError;
use super::report::{Measured, Row};
use crate::query::pencil::Method;

type PlotResult = Result<(), Box<dyn std::error::Error + Send + Sync>>;

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

fn plot_error(path: &Path) -> impl FnOnce(Box<dyn std::error::Error + Send + Sync>) -> BenchError {
    let path = path.to_owned();
    move |e| BenchError::Plot {
        path,
        message: e.to_string(),
    }
}

/// The configurations of `rows` in order of first appearance: the key.
fn key(rows: &[&Row]) -> Vec<String> {
    let mut labels: Vec<String> = Vec::new();
    for r in rows.iter().filter(|r| r.config.is_some()) {
        let l = r.label();
        if !labels.contains(&l) {
            labels.push(l);
        }
    }
    labels
}

fn number(key: &[String], row: &Row) -> usize {
    key.iter()
        .position(|l| *l == row.label())
        .map_or(0, |i| i + 1)
}

/// What a mark in the key stands for.
enum Mark {
    /// A dashed line: a reference speed.
    Line(RGBColor),
    /// A dot: qvis configurations.
    Dot(RGBColor),
    /// A triangle: qvis configurations answering pencils by coarse rays.
    Triangle(RGBColor),
    /// A ring: qvis configurations answering pencils by snapped lines.
    Ring(RGBColor),
}

/// Draw the key in `area`: the marks first, then one line per configuration.
/// Outside the charts, so it never hides a point.
fn draw_key<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    marks: &[(String, Mark)],
    key: &[String],
) -> PlotResult
where
    DB::ErrorType: 'static,
{
    let font = ("sans-serif", 13).into_font();
    let mut y = 30;
    for (text, mark) in marks {
        match *mark {
            Mark::Line(c) => {
                area.draw(&PathElement::new(
                    [(10, y + 6), (22, y + 6)],
                    c.stroke_width(2),
                ))?;
                area.draw(&PathElement::new(
                    [(26, y + 6), (38, y + 6)],
                    c.stroke_width(2),
                ))?;
            }
            Mark::Dot(c) => area.draw(&Circle::new((24, y + 6), 4, c.filled()))?,
            Mark::Triangle(c) => area.draw(&TriangleMarker::new((24, y + 6), 5, c.filled()))?,
            Mark::Ring(c) => area.draw(&Circle::new((24, y + 6), 5, c.stroke_width(2)))?,
        }
        area.draw(&Text::new(text.clone(), (46, y), font.clone()))?;
        y += 18;
    }
    y += 14;
    area.draw(&Text::new(
        "configurations",
        (10, y),
        font.clone().style(FontStyle::Bold),
    ))?;
    for (i, label) in key.iter().enumerate() {
        y += 18;
        area.draw(&Text::new(
            format!("{:>2}  {label}", i + 1),
            (10, y),
            font.clone(),
        ))?;
    }
    Ok(())
}

/// An axis range from 0 (or `lo`) to a little above the largest value.
fn upper(values: impl Iterator<Item = f64>, floor: f64) -> f64 {
    values.filter(|v| v.is_finite()).fold(floor, f64::max) * 1.12
}

/// Segment throughput (1 thread) against misclassification, one panel per
/// workload, the exact reference as a dashed line at its own throughput.
pub fn segments(rows: &[&Row], path: &Path) -> Result<(), BenchError> {
    draw_segments(rows, path).map_err(plot_error(path))
}

fn draw_segments(rows: &[&Row], path: &Path) -> PlotResult {
    let key = key(rows);
    let seg: Vec<&Row> = rows
        .iter()
        .copied()
        .filter(|r| r.confusion().is_some())
        .collect();
    let mut workloads: Vec<String> = Vec::new();
    for r in &seg {
        if !workloads.contains(&r.workload()) {
            workloads.push(r.workload());
        }
    }
    let root = SVGBackend::new(path, (1500, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let (charts, side) = root.split_horizontally(1080);
    let scene = rows.first().map_or(String::new(), |r| r.scene.clone());
    let charts = charts.titled(
        &format!("{scene}: segment throughput (1 thread) against misclassification"),
        ("sans-serif", 20),
    )?;
    let panels = charts.split_evenly((2, 2));
    for (panel, w) in panels.iter().zip(&workloads) {
        let of: Vec<&Row> = seg.iter().copied().filter(|r| &r.workload() == w).collect();
        let exact = of
            .iter()
            .find(|r| r.config.is_none())
            .map(|r| r.speed.single / 1e6);
        let approx: Vec<(f64, f64, usize)> = of
            .iter()
            .filter(|r| r.config.is_some())
            .map(|r| {
                let c = r.confusion().unwrap_or_default();
                (100.0 * c.rate(), r.speed.single / 1e6, number(&key, r))
            })
            .collect();
        let x_max = upper(approx.iter().map(|p| p.0), 1.0);
        let y_max = upper(approx.iter().map(|p| p.1).chain(exact), 0.1);
        let mut chart = ChartBuilder::on(panel)
            .caption(w, ("sans-serif", 16))
            .margin(12)
            .x_label_area_size(38)
            .y_label_area_size(52)
            .build_cartesian_2d(0f64..x_max, 0f64..y_max)?;
        chart
            .configure_mesh()
            .x_desc("misclassified %")
            .y_desc("M segments/s")
            .draw()?;
        if let Some(e) = exact {
            chart.draw_series(DashedLineSeries::new(
                [(0.0, e), (x_max, e)],
                6,
                4,
                PALETTE[3].stroke_width(2),
            ))?;
        }
        chart.draw_series(approx.iter().map(|&(x, y, n)| {
            EmptyElement::at((x, y))
                + Circle::new((0, 0), 4, PALETTE[0].filled())
                + Text::new(n.to_string(), (5, -14), ("sans-serif", 12))
        }))?;
    }
    let marks = [
        ("exact (obvhs), error 0".to_owned(), Mark::Line(PALETTE[3])),
        ("qvis configuration".to_owned(), Mark::Dot(PALETTE[0])),
    ];
    draw_key(&side, &marks, &key)?;
    root.present()?;
    Ok(())
}

/// Pencils per second (all threads, log scale) against the mean absolute
/// error, one colour per sample count, dots by samples, triangles by
/// coarse rays and rings by snapped lines, the exact reference's speed at
/// each count as a dashed line of the same colour (a cross at its own
/// sampling error).
pub fn pencils(rows: &[&Row], path: &Path) -> Result<(), BenchError> {
    draw_pencils(rows, path).map_err(plot_error(path))
}

fn draw_pencils(rows: &[&Row], path: &Path) -> PlotResult {
    let key = key(rows);
    let pen: Vec<(&Row, u32, f64)> = rows
        .iter()
        .filter_map(|r| match r.measured {
            Measured::Pencils { samples, error, .. } => Some((*r, samples, error.mean_absolute)),
            Measured::Segments { .. } => None,
        })
        .collect();
    if pen.is_empty() {
        return Ok(());
    }
    let mut counts: Vec<u32> = pen.iter().map(|p| p.1).collect();
    counts.sort_unstable();
    counts.dedup();
    let x_max = upper(pen.iter().map(|p| p.2), 0.01);
    let speeds = || pen.iter().map(|p| p.0.speed.all).filter(|v| *v > 0.0);
    let y_min = speeds().fold(f64::INFINITY, f64::min) / 1.5;
    let y_max = speeds().fold(1.0, f64::max) * 1.5;
    let root = SVGBackend::new(path, (1400, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let (chart_area, side) = root.split_horizontally(980);
    let scene = rows.first().map_or(String::new(), |r| r.scene.clone());
    let mut chart = ChartBuilder::on(&chart_area)
        .caption(
            format!("{scene}: point → light pencils per second against mean absolute error"),
            ("sans-serif", 18),
        )
        .margin(14)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(0f64..x_max, (y_min..y_max).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("mean |visibility − exact (dense)|")
        .y_desc("pencils/s, all threads")
        .y_label_formatter(&|v| format!("{v:.0}"))
        .draw()?;
    let mut marks = Vec::new();
    for (i, &s) in counts.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        if let Some(exact) = pen.iter().find(|p| p.1 == s && p.0.config.is_none()) {
            let e = exact.0.speed.all;
            chart.draw_series(DashedLineSeries::new(
                [(0.0, e), (x_max, e)],
                6,
                4,
                colour.stroke_width(1),
            ))?;
            // Its own error is the sampling error at S: a cross where it stands.
            chart.draw_series(std::iter::once(Cross::new(
                (exact.2, e),
                6,
                colour.stroke_width(2),
            )))?;
            marks.push((format!("exact (obvhs), S = {s}"), Mark::Line(colour)));
        }
        let of = |method| {
            pen.iter()
                .filter(move |p| p.1 == s && p.0.config.is_some() && p.0.method() == Some(method))
        };
        let label = |p: &(&Row, u32, f64)| {
            Text::new(number(&key, p.0).to_string(), (5, -14), ("sans-serif", 12))
        };
        chart.draw_series(of(Method::Samples).map(|p| {
            EmptyElement::at((p.2, p.0.speed.all))
                + Circle::new((0, 0), 4, colour.filled())
                + label(p)
        }))?;
        chart.draw_series(of(Method::Coarse).map(|p| {
            EmptyElement::at((p.2, p.0.speed.all))
                + TriangleMarker::new((0, 0), 5, colour.filled())
                + label(p)
        }))?;
        chart.draw_series(of(Method::Snapped).map(|p| {
            EmptyElement::at((p.2, p.0.speed.all))
                + Circle::new((0, 0), 5, colour.stroke_width(2))
                + label(p)
        }))?;
        marks.push((format!("qvis, S = {s}"), Mark::Dot(colour)));
        if of(Method::Coarse).next().is_some() {
            marks.push((format!("qvis coarse rays, S = {s}"), Mark::Triangle(colour)));
        }
        if of(Method::Snapped).next().is_some() {
            marks.push((format!("qvis snapped lines, S = {s}"), Mark::Ring(colour)));
        }
    }
    draw_key(&side, &marks, &key)?;
    root.present()?;
    Ok(())
}

/// Segments per second (1 thread) against triangle count, log–log, for
/// qvis and for the exact reference.
pub fn scaling(rows: &[Row], path: &Path) -> Result<(), BenchError> {
    draw_scaling(rows, path).map_err(plot_error(path))
}

fn draw_scaling(rows: &[Row], path: &Path) -> PlotResult {
    let points: Vec<(f64, f64, f64)> = rows
        .iter()
        .filter(|r| r.config.is_some() && r.confusion().is_some())
        .map(|r| {
            (
                r.triangles as f64,
                r.speed.single / 1e6,
                r.exact.single / 1e6,
            )
        })
        .collect();
    if points.is_empty() {
        return Ok(());
    }
    let x_min = points.iter().map(|p| p.0).fold(f64::INFINITY, f64::min) / 1.5;
    let x_max = points.iter().map(|p| p.0).fold(1.0, f64::max) * 1.5;
    let ys = || points.iter().flat_map(|p| [p.1, p.2]).filter(|v| *v > 0.0);
    let y_min = ys().fold(f64::INFINITY, f64::min) / 1.5;
    let y_max = ys().fold(0.0, f64::max) * 1.5;
    let config = rows
        .iter()
        .find_map(|r| r.config)
        .map(|(c, _)| c.to_string());
    let root = SVGBackend::new(path, (1000, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "segment throughput (1 thread, uniform) against triangles; qvis {}",
                config.unwrap_or_default()
            ),
            ("sans-serif", 17),
        )
        .margin(16)
        .x_label_area_size(42)
        .y_label_area_size(60)
        .build_cartesian_2d((x_min..x_max).log_scale(), (y_min..y_max).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("triangles")
        .y_desc("M segments/s")
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| format!("{v:.2}"))
        .draw()?;
    for (name, colour, pick) in [
        ("qvis", PALETTE[0], 1usize),
        ("exact (obvhs)", PALETTE[3], 2usize),
    ] {
        let series: Vec<(f64, f64)> = points
            .iter()
            .map(|p| (p.0, if pick == 1 { p.1 } else { p.2 }))
            .collect();
        chart
            .draw_series(LineSeries::new(series.clone(), colour.stroke_width(2)))?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], colour));
        chart.draw_series(series.iter().map(|&p| Circle::new(p, 4, colour.filled())))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
