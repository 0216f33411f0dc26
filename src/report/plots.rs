//! The report's figures as SVG text, drawn with `plotters`' SVG backend (no fonts: text goes
//! into the SVG as `<text>` and the browser renders it). Each figure marks the stops as
//! vertical lines labelled with their category and cause, and shades the intervals where the
//! supervisor was latched.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::Stop;

/// A figure could not be drawn (the SVG backend writes into a string; this does not happen
/// with finite data, but is reported rather than unwrapped).
#[derive(Debug, thiserror::Error)]
#[error("drawing the figure {figure}: {what}")]
pub struct PlotError {
    pub figure: String,
    pub what: String,
}

/// Width of every figure, px.
pub const WIDTH: u32 = 1100;

/// One line: its name and its points (x, y).
pub struct Line<'a> {
    pub name: &'a str,
    pub points: &'a [(f64, f64)],
}

/// Stops and latched intervals, drawn on every time axis.
pub struct Marks<'a> {
    pub stops: &'a [Stop],
    pub latched: &'a [(f64, f64, String)],
}

fn range(lines: &[Line<'_>]) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in lines.iter().flat_map(|l| l.points.iter()) {
        if p.1.is_finite() {
            lo = lo.min(p.1);
            hi = hi.max(p.1);
        }
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.06).max(1e-9 + lo.abs().max(hi.abs()) * 1e-6);
    (lo - pad, hi + pad)
}

fn colour(i: usize) -> RGBColor {
    const C: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
        RGBColor(188, 189, 34),
    ];
    C[i % C.len()]
}

/// Draws `lines` against time on `area` with the marks, its x range `x`.
fn panel(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    title: &str,
    y_desc: &str,
    x: (f64, f64),
    lines: &[Line<'_>],
    marks: &Marks<'_>,
) -> Result<(), String> {
    let (y0, y1) = range(lines);
    let mut ch = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(70)
        .build_cartesian_2d(x.0..x.1, y0..y1)
        .map_err(|e| e.to_string())?;
    ch.configure_mesh()
        .x_desc("t (s)")
        .y_desc(y_desc)
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| e.to_string())?;
    let shade = RGBColor(214, 39, 40).mix(0.12).filled();
    ch.draw_series(
        marks
            .latched
            .iter()
            .map(|(a, b, _)| Rectangle::new([(*a, y0), (*b, y1)], shade)),
    )
    .map_err(|e| e.to_string())?;
    for (i, l) in lines.iter().enumerate() {
        let c = colour(i);
        ch.draw_series(LineSeries::new(l.points.iter().copied(), c.stroke_width(1)))
            .map_err(|e| e.to_string())?
            .label(l.name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    let red = RGBColor(214, 39, 40);
    for (i, s) in marks.stops.iter().enumerate() {
        ch.draw_series(std::iter::once(PathElement::new(
            vec![(s.t_s, y0), (s.t_s, y1)],
            red.stroke_width(2),
        )))
        .map_err(|e| e.to_string())?;
        let y = y1 - (y1 - y0) * (0.04 + 0.07 * (i % 4) as f64);
        let label = format!("cat {} {}: {}", s.category, s.class, s.cause);
        let label: String = label.chars().take(70).collect();
        ch.draw_series(std::iter::once(Text::new(
            label,
            (s.t_s, y),
            ("sans-serif", 12).into_font().color(&red),
        )))
        .map_err(|e| e.to_string())?;
    }
    ch.configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .label_font(("sans-serif", 12))
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(())
}

fn svg(
    figure: &str,
    height: u32,
    draw: impl FnOnce(&DrawingArea<SVGBackend<'_>, Shift>) -> Result<(), String>,
) -> Result<String, PlotError> {
    let mut buf = String::new();
    let err = |what: String| PlotError {
        figure: figure.to_string(),
        what,
    };
    {
        let root = SVGBackend::with_string(&mut buf, (WIDTH, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        draw(&root).map_err(err)?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    Ok(buf)
}

/// A time figure of one or more panels stacked, sharing the time axis `x`: each panel is
/// (title, y unit, lines).
pub fn time_figure(
    figure: &str,
    x: (f64, f64),
    panels: &[(&str, &str, Vec<Line<'_>>)],
    marks: &Marks<'_>,
) -> Result<String, PlotError> {
    let x = if x.1 > x.0 { x } else { (x.0, x.0 + 1.0) };
    let h = 260 * panels.len().max(1) as u32;
    svg(figure, h, |root| {
        let areas = root.split_evenly((panels.len().max(1), 1));
        for (a, (title, unit, lines)) in areas.iter().zip(panels) {
            panel(a, title, unit, x, lines, marks)?;
        }
        Ok(())
    })
}

/// A histogram: `bins` as `[lower edge, count]` of width `width`, with the p50, p99 and max
/// marked.
pub fn histogram(
    figure: &str,
    x_desc: &str,
    width: f64,
    bins: &[[f64; 2]],
    marks: [(&str, f64); 3],
) -> Result<String, PlotError> {
    let xmax = bins
        .iter()
        .map(|b| b[0] + width)
        .chain(marks.iter().map(|m| m.1))
        .fold(width, f64::max);
    let ymax = bins.iter().map(|b| b[1]).fold(1.0, f64::max) * 1.12;
    svg(figure, 300, |root| {
        let mut ch = ChartBuilder::on(root)
            .caption(figure, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(32)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..xmax * 1.02, 0.0..ymax)
            .map_err(|e| e.to_string())?;
        ch.configure_mesh()
            .x_desc(x_desc)
            .y_desc("ticks")
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| e.to_string())?;
        let c = colour(0);
        ch.draw_series(
            bins.iter()
                .map(|b| Rectangle::new([(b[0], 0.0), (b[0] + width, b[1])], c.mix(0.8).filled())),
        )
        .map_err(|e| e.to_string())?;
        for (i, (name, v)) in marks.iter().enumerate() {
            let m = colour(i + 1);
            ch.draw_series(std::iter::once(PathElement::new(
                vec![(*v, 0.0), (*v, ymax)],
                m.stroke_width(2),
            )))
            .map_err(|e| e.to_string())?
            .label(format!("{name} {v:.1}"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], m.stroke_width(2)));
        }
        ch.configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .label_font(("sans-serif", 12))
            .draw()
            .map_err(|e| e.to_string())?;
        Ok(())
    })
}
