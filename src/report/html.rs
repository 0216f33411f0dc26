//! The report as one self-contained HTML page: inline SVG figures ([`super::plots`]), tables,
//! no scripts and no external resources. Numbers are written with fixed decimals.

use std::fmt::Write as _;

use super::data::RunData;
use super::plots::{self, Line, Marks, PlotError};
use super::series::{MAX_POINTS, joint_series as series};
use super::{Report, decimate, iso_run::IsoReport};

/// `s` with `&`, `<`, `>` and `"` escaped.
pub fn escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            c => o.push(c),
        }
    }
    o
}

const STYLE: &str = "body{font-family:sans-serif;margin:24px;max-width:1140px;color:#222}\
table{border-collapse:collapse;margin:8px 0 16px}td,th{border:1px solid #ccc;padding:3px 8px;\
text-align:right}th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}\
.note{color:#8a4b00}figure{margin:8px 0}";

fn table(out: &mut String, head: &[&str], rows: &[Vec<String>]) {
    out.push_str("<table><tr>");
    for h in head {
        let _ = write!(out, "<th>{}</th>", escape(h));
    }
    out.push_str("</tr>\n");
    for r in rows {
        out.push_str("<tr>");
        for c in r {
            let _ = write!(out, "<td>{}</td>", escape(c));
        }
        out.push_str("</tr>\n");
    }
    out.push_str("</table>\n");
}

fn summary(out: &mut String, r: &Report) {
    out.push_str("<h2>Summary</h2>\n");
    let q = |h: &Option<super::Hist>| {
        h.as_ref().map_or("not recorded".to_string(), |h| {
            format!("{:.1} / {:.1} / {:.1}", h.p50_us, h.p99_us, h.max_us)
        })
    };
    let mut rows = vec![
        vec!["duration".into(), format!("{:.3} s", r.duration_s)],
        vec!["control ticks recorded".into(), r.ticks.to_string()],
        vec!["stops".into(), r.stops.len().to_string()],
        vec![
            "causes".into(),
            if r.stops.is_empty() {
                "none".into()
            } else {
                r.stops
                    .iter()
                    .map(|s| s.cause.clone())
                    .collect::<Vec<_>>()
                    .join("; ")
            },
        ],
        vec![
            "lateness p50 / p99 / max".into(),
            format!("{} µs", q(&r.lateness)),
        ],
        vec![
            "compute p50 / p99 / max".into(),
            format!("{} µs", q(&r.compute)),
        ],
        vec!["drops (queue + recorder)".into(), r.drops.to_string()],
    ];
    for (j, name) in r.joints.iter().enumerate() {
        rows.push(vec![
            format!("max tracking error, {name}"),
            format!(
                "{:.6} rad (RMS {:.6})",
                r.tracking_max_rad.get(j).copied().unwrap_or(0.0),
                r.tracking_rms_rad.get(j).copied().unwrap_or(0.0)
            ),
        ]);
    }
    table(out, &["figure", "value"], &rows);
    let rows: Vec<Vec<String>> = r
        .buses
        .iter()
        .map(|(b, s)| {
            let pct = |v: Option<f64>| v.map_or("unknown".into(), |v| format!("{v:.1} %"));
            vec![
                b.clone(),
                s.rx.to_string(),
                s.tx.to_string(),
                s.dropped.to_string(),
                s.errors.to_string(),
                pct(s.load_mean_pct),
                pct(s.load_max_pct),
            ]
        })
        .collect();
    table(
        out,
        &[
            "bus",
            "frames rx",
            "frames tx",
            "dropped",
            "error frames",
            "load mean",
            "load max",
        ],
        &rows,
    );
    if !r.stops.is_empty() {
        let rows: Vec<Vec<String>> = r
            .stops
            .iter()
            .map(|s| {
                vec![
                    format!("{:.3}", s.t_s),
                    s.category.to_string(),
                    s.class.clone(),
                    s.cause.clone(),
                    format!("{:.1}", s.latency_us),
                ]
            })
            .collect();
        table(
            out,
            &["t (s)", "category", "class", "cause", "latency (µs)"],
            &rows,
        );
    }
}

fn figures(out: &mut String, r: &Report, d: &RunData) -> Result<(), PlotError> {
    let Some((t0, _)) = d.span_ns() else {
        return Ok(());
    };
    let x = (0.0, r.duration_s);
    let marks = Marks {
        stops: &r.stops,
        latched: &r.latched,
    };
    for (j, name) in r.joints.iter().enumerate() {
        let reference = series(d, t0, j, |s| &s.reference);
        let actual = series(d, t0, j, |s| &s.position);
        let error = series(d, t0, j, |s| &s.error);
        let title = format!("{name}: reference and actual position");
        let svg = plots::time_figure(
            &format!("joint {name}"),
            x,
            &[
                (
                    title.as_str(),
                    "rad",
                    vec![
                        Line {
                            name: "reference",
                            points: &reference,
                        },
                        Line {
                            name: "actual",
                            points: &actual,
                        },
                    ],
                ),
                (
                    "tracking error (reference − actual)",
                    "rad",
                    vec![Line {
                        name: "error",
                        points: &error,
                    }],
                ),
            ],
            &marks,
        )?;
        let _ = writeln!(
            out,
            "<h3>Joint {}</h3>\n<figure>{svg}</figure>",
            escape(name)
        );
    }
    let t_ns: Vec<f64> = d
        .commands
        .iter()
        .map(|c| c.t_ns.saturating_sub(t0) as f64 / 1e9)
        .collect();
    let torques: Vec<Vec<(f64, f64)>> = (0..r.joints.len())
        .map(|j| {
            let pts: Vec<(f64, f64)> = d
                .commands
                .iter()
                .zip(&t_ns)
                .map(|(c, t)| (*t, c.effort.get(j).copied().unwrap_or(f64::NAN)))
                .collect();
            decimate(&pts, MAX_POINTS)
        })
        .collect();
    let lines: Vec<Line<'_>> = r
        .joints
        .iter()
        .zip(&torques)
        .map(|(n, p)| Line { name: n, points: p })
        .collect();
    let svg = plots::time_figure(
        "torque",
        x,
        &[("torque command per joint", "N·m", lines)],
        &marks,
    )?;
    let _ = writeln!(out, "<h2>Torque commands</h2>\n<figure>{svg}</figure>");
    Ok(())
}

fn timing_and_load(out: &mut String, r: &Report) -> Result<(), PlotError> {
    out.push_str("<h2>Loop timing</h2>\n");
    for (name, h) in [("lateness", &r.lateness), ("compute time", &r.compute)] {
        match h {
            Some(h) if !h.bins.is_empty() => {
                let svg = plots::histogram(
                    &format!("{name} ({} ticks)", h.samples),
                    &format!("{name} (µs)"),
                    h.bin_us,
                    &h.bins,
                    [("p50", h.p50_us), ("p99", h.p99_us), ("max", h.max_us)],
                )?;
                let _ = writeln!(out, "<figure>{svg}</figure>");
            }
            _ => {
                let _ = writeln!(
                    out,
                    "<p class=\"note\">No {name} histogram in the recording.</p>"
                );
            }
        }
    }
    if r.buses.is_empty() {
        return Ok(());
    }
    let pts: Vec<(String, Vec<(f64, f64)>)> = r
        .buses
        .iter()
        .map(|(b, s)| (b.clone(), s.load.iter().map(|p| (p[0], p[1])).collect()))
        .collect();
    let lines: Vec<Line<'_>> = pts
        .iter()
        .map(|(n, p)| Line { name: n, points: p })
        .collect();
    let pct = r.buses.values().all(|b| b.load_is_pct);
    let unit = if pct { "%" } else { "frames/s" };
    let window = r.buses.values().next().map_or(0.1, |b| b.load_window_s);
    let title = format!("bus load per {:.0} ms window ({unit})", window * 1e3);
    let x = (0.0, r.duration_s.max(window));
    let marks = Marks {
        stops: &r.stops,
        latched: &r.latched,
    };
    let svg = plots::time_figure("bus load", x, &[(title.as_str(), unit, lines)], &marks)?;
    let _ = writeln!(out, "<h2>Bus load</h2>\n<figure>{svg}</figure>");
    Ok(())
}

fn iso(out: &mut String, iso: &IsoReport) {
    let _ = writeln!(
        out,
        "<h2>ISO 9283 (book ch. 15)</h2>\n<p>{} complete cycles. Positions in the base frame; \
         AP = barycentre − command (ISO's sign); RP = l̄ + 3·S_l; orientation deviations are \
         the rotation vector of R·R_cᵀ about the base axes.</p>",
        iso.cycles
    );
    let mm = |v: f64| format!("{:.4}", v * 1e3);
    let mrad = |v: f64| format!("{:.4}", v * 1e3);
    let rows: Vec<Vec<String>> = iso
        .poses
        .iter()
        .map(|p| {
            let s = &p.stats;
            vec![
                p.pose.clone(),
                format!(
                    "{:.4}, {:.4}, {:.4}",
                    p.command_m[0], p.command_m[1], p.command_m[2]
                ),
                s.position.n.to_string(),
                mm(s.position.ap_xyz_m[0]),
                mm(s.position.ap_xyz_m[1]),
                mm(s.position.ap_xyz_m[2]),
                mm(s.position.ap_m),
                mm(s.position.rp_m),
                mrad(s.ap_abc_rad[0]),
                mrad(s.ap_abc_rad[1]),
                mrad(s.ap_abc_rad[2]),
                mrad(s.rp_abc_rad.iter().fold(0.0, |a, b| a.max(*b))),
                format!("{:.3}", p.settle_mean_s),
                p.unsettled.to_string(),
            ]
        })
        .collect();
    table(
        out,
        &[
            "pose",
            "command (m)",
            "cycles",
            "AP_x (mm)",
            "AP_y (mm)",
            "AP_z (mm)",
            "AP_P (mm)",
            "RP (mm)",
            "AP_a (mrad)",
            "AP_b (mrad)",
            "AP_c (mrad)",
            "max RP_abc (mrad)",
            "settle (s)",
            "unsettled",
        ],
        &rows,
    );
    match (&iso.path, &iso.path_missing) {
        (Some(p), _) => table(
            out,
            &[
                "linear path",
                "length (mm)",
                "cycles",
                "planes",
                "AT_P (mm)",
                "RT_P (mm)",
            ],
            &[vec![
                format!(
                    "({:.4}, {:.4}, {:.4}) → ({:.4}, {:.4}, {:.4})",
                    p.start_m[0], p.start_m[1], p.start_m[2], p.end_m[0], p.end_m[1], p.end_m[2]
                ),
                mm(p.stats.length_m),
                p.stats.cycles.to_string(),
                p.stats.planes.to_string(),
                mm(p.stats.at_m),
                mm(p.stats.rt_m),
            ]],
        ),
        (None, Some(why)) => {
            let _ = writeln!(
                out,
                "<p class=\"note\">No path figures: {}</p>",
                escape(why)
            );
        }
        (None, None) => {}
    }
}

/// The whole page.
pub fn page(r: &Report, d: &RunData) -> Result<String, PlotError> {
    let mut out = String::new();
    let _ = write!(
        out,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>cangate report: {0}</title><style>{STYLE}</style></head><body>\n\
         <h1>cangate report: {0}</h1>\n",
        escape(&r.recording)
    );
    for m in &r.missing {
        let _ = writeln!(out, "<p class=\"note\">Missing: {}</p>", escape(m));
    }
    if r.damage_count > 0 {
        let _ = writeln!(
            out,
            "<p class=\"note\">The recording is damaged ({} problems); the report covers what \
             could be read. First: {}</p>",
            r.damage_count,
            escape(r.damage.first().map_or("", String::as_str))
        );
    }
    summary(&mut out, r);
    if let Some(i) = &r.iso9283 {
        iso(&mut out, i);
    }
    figures(&mut out, r, d)?;
    timing_and_load(&mut out, r)?;
    out.push_str("</body></html>\n");
    Ok(out)
}
