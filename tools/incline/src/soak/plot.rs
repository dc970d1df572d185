//! The soak's plots (SVG, no dependencies): RSS per role and p99 latency
//! over simulated time, faults marked.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};

use super::faults::FaultRecord;
use super::{LatencyPoint, ResourceSample};

const W: f64 = 900.0;
const H: f64 = 360.0;
const L: f64 = 70.0;
const R: f64 = 160.0;
const T: f64 = 30.0;
const B: f64 = 45.0;
const COLORS: [&str; 6] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b",
];

struct Series {
    label: String,
    points: Vec<(f64, f64)>,
}

fn chart(title: &str, y_label: &str, series: &[Series], faults: &[FaultRecord]) -> String {
    let xs = series.iter().flat_map(|s| s.points.iter().map(|p| p.0));
    let x_max = xs.fold(1.0f64, f64::max);
    let y_max = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .fold(0.0f64, f64::max)
        .max(1e-9)
        * 1.1;
    let px = |x: f64| L + x / x_max * (W - L - R);
    let py = |y: f64| H - B - y / y_max * (H - T - B);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="{W}" height="{H}" fill="white"/>"#);
    let _ = writeln!(s, r#"<text x="{L}" y="18" font-size="14">{title}</text>"#);
    // Axes and ticks.
    let _ = writeln!(
        s,
        r#"<line x1="{L}" y1="{}" x2="{}" y2="{}" stroke="black"/><line x1="{L}" y1="{T}" x2="{L}" y2="{}" stroke="black"/>"#,
        H - B,
        W - R,
        H - B,
        H - B
    );
    for i in 0..=5 {
        let x = x_max * i as f64 / 5.0;
        let y = y_max * i as f64 / 5.0;
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{}" text-anchor="middle">{x:.0}</text><text x="{}" y="{:.1}" text-anchor="end">{y:.1}</text>"#,
            px(x),
            H - B + 16.0,
            L - 6.0,
            py(y) + 4.0
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" text-anchor="middle">simulated hours</text><text x="14" y="{}" transform="rotate(-90 14 {})" text-anchor="middle">{y_label}</text>"#,
        (L + W - R) / 2.0,
        H - 8.0,
        H / 2.0,
        H / 2.0
    );
    // Faults: a thin vertical line each.
    for f in faults {
        let x = px(f.sim_h);
        let _ = writeln!(
            s,
            r##"<line x1="{x:.1}" y1="{T}" x2="{x:.1}" y2="{}" stroke="#999" stroke-dasharray="2,3"><title>{} {} at {:.2} h</title></line>"##,
            H - B,
            f.kind,
            f.target,
            f.sim_h
        );
    }
    for (i, se) in series.iter().enumerate() {
        let c = COLORS[i % COLORS.len()];
        let pts: Vec<String> = se
            .points
            .iter()
            .map(|&(x, y)| format!("{:.1},{:.1}", px(x), py(y)))
            .collect();
        let _ = writeln!(
            s,
            r#"<polyline fill="none" stroke="{c}" stroke-width="1.5" points="{}"/>"#,
            pts.join(" ")
        );
        let ly = T + 16.0 * i as f64 + 10.0;
        let _ = writeln!(
            s,
            r#"<line x1="{}" y1="{ly}" x2="{}" y2="{ly}" stroke="{c}" stroke-width="2"/><text x="{}" y="{}">{}</text>"#,
            W - R + 10.0,
            W - R + 30.0,
            W - R + 35.0,
            ly + 4.0,
            se.label
        );
    }
    let _ = writeln!(
        s,
        r##"<text x="{}" y="{}" fill="#666">dashed: faults</text>"##,
        W - R + 10.0,
        T + 16.0 * series.len() as f64 + 14.0
    );
    s.push_str("</svg>\n");
    s
}

/// `rss.svg` (largest RSS of each role per simulated hour) and
/// `latency.svg` (p99 end to end per simulated hour).
pub fn write_plots(
    out: &Path,
    samples: &[ResourceSample],
    latency: &[LatencyPoint],
    faults: &[FaultRecord],
) -> Result<()> {
    let mut by_role: BTreeMap<&str, BTreeMap<u64, f64>> = BTreeMap::new();
    for r in samples {
        let e = by_role
            .entry(r.role.as_str())
            .or_default()
            .entry(r.sim_h.to_bits())
            .or_insert(0.0);
        *e = e.max(r.rss_mb);
    }
    let series: Vec<Series> = by_role
        .into_iter()
        .map(|(role, m)| {
            let mut points: Vec<(f64, f64)> =
                m.into_iter().map(|(h, v)| (f64::from_bits(h), v)).collect();
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            Series {
                label: format!("{role} (max)"),
                points,
            }
        })
        .collect();
    let rss = chart("RSS per role", "RSS, MB", &series, faults);
    std::fs::write(out.join("rss.svg"), rss).context("writing rss.svg")?;
    let lat = chart(
        "p99 latency, end to end (histogram bucket bound)",
        "p99, ms",
        &[Series {
            label: "p99".into(),
            points: latency.iter().map(|p| (p.sim_h, p.p99_ms)).collect(),
        }],
        faults,
    );
    std::fs::write(out.join("latency.svg"), lat).context("writing latency.svg")?;
    Ok(())
}
