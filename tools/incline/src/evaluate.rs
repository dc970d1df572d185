//! `incline evaluate`: estimates against a reference orientation and offset.
//! JSON on stdout (RMS inclination and tilt error, offset error over time and
//! whether the reported sd was honest), optionally an SVG plot.

use anyhow::{bail, Context, Result};
use incline_filter::params::Axis;
use serde::Serialize;
use std::path::Path;

/// One reference row.
pub struct TruthRow {
    /// Time, s.
    pub t: f64,
    /// True up vector (unit), sensor frame.
    pub up: [f64; 3],
    /// True offset, m/s^2, when the file has it.
    pub offset: Option<[f64; 3]>,
}

/// One estimate row (the columns evaluation needs).
pub struct EstRow {
    t: f64,
    incl: f64,
    up: [f64; 3],
    b: [f64; 3],
    sb: [f64; 3],
}

fn columns(header: &str, want: &[&str]) -> Result<Vec<Option<usize>>> {
    let names: Vec<&str> = header.trim().split(',').map(|s| s.trim()).collect();
    Ok(want
        .iter()
        .map(|w| names.iter().position(|n| n == w))
        .collect())
}

fn parse_rows(path: &Path, want: &[&str], required: usize) -> Result<Vec<Vec<f64>>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header = lines
        .next()
        .with_context(|| format!("{}: empty file", path.display()))?;
    let cols = columns(header, want)?;
    for (i, c) in cols.iter().enumerate().take(required) {
        if c.is_none() {
            bail!("{}: no column `{}` in the header", path.display(), want[i]);
        }
    }
    let mut rows = Vec::new();
    let mut skipped = 0usize;
    for line in lines {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.trim_end_matches('\r').split(',').collect();
        let vals: Option<Vec<f64>> = cols
            .iter()
            .map(|c| match c {
                Some(i) => f.get(*i).and_then(|v| v.trim().parse().ok()),
                None => Some(f64::NAN),
            })
            .collect();
        match vals {
            Some(v) => rows.push(v),
            None => skipped += 1,
        }
    }
    if skipped > 0 {
        eprintln!("{}: {skipped} malformed rows skipped", path.display());
    }
    Ok(rows)
}

/// Read a reference file `t,upx,upy,upz[,bx,by,bz]`.
pub fn read_truth(path: &Path) -> Result<Vec<TruthRow>> {
    let rows = parse_rows(path, &["t", "upx", "upy", "upz", "bx", "by", "bz"], 4)?;
    Ok(rows
        .into_iter()
        .map(|r| TruthRow {
            t: r[0],
            up: [r[1], r[2], r[3]],
            offset: (r[4].is_finite() && r[5].is_finite() && r[6].is_finite())
                .then_some([r[4], r[5], r[6]]),
        })
        .collect())
}

fn read_estimates(path: &Path) -> Result<Vec<EstRow>> {
    let rows = parse_rows(
        path,
        &[
            "t", "incl_deg", "upx", "upy", "upz", "bx", "by", "bz", "sbx", "sby", "sbz",
        ],
        11,
    )?;
    Ok(rows
        .into_iter()
        .map(|r| EstRow {
            t: r[0],
            incl: r[1],
            up: [r[2], r[3], r[4]],
            b: [r[5], r[6], r[7]],
            sb: [r[8], r[9], r[10]],
        })
        .collect())
}

#[derive(Serialize)]
struct OffsetPoint {
    t: f64,
    error_mps2: [f64; 3],
    sd_mps2: [f64; 3],
}

#[derive(Serialize)]
struct OffsetReport {
    final_error_mps2: [f64; 3],
    final_sd_mps2: [f64; 3],
    rms_error_mps2: [f64; 3],
    /// max over time and axes of |error| / (3 sd + 0.05): <= 1 is honest.
    worst_error_over_3sd_plus_0_05: f64,
    honest: bool,
    error_over_time: Vec<OffsetPoint>,
}

#[derive(Serialize)]
struct Report {
    samples: usize,
    rms_incl_deg: f64,
    rms_tilt_deg: f64,
    mean_incl_error_deg: f64,
    max_abs_incl_error_deg: f64,
    p95_abs_incl_error_deg: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    offset: Option<OffsetReport>,
}

/// One baseline's figures beside ours (`--baseline LABEL=FILE`).
#[derive(Serialize)]
struct BaselineReport {
    label: String,
    file: String,
    samples: usize,
    rms_incl_deg: f64,
    rms_tilt_deg: f64,
    mean_incl_error_deg: f64,
    max_abs_incl_error_deg: f64,
    p95_abs_incl_error_deg: f64,
}

#[derive(Serialize)]
struct FullReport {
    #[serde(flatten)]
    ours: Report,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    baselines: Vec<BaselineReport>,
}

/// A baseline to compare with: `LABEL=FILE` (or a bare FILE, labelled by
/// its file name).
#[derive(Debug, Clone)]
pub struct Baseline {
    /// The name in the table and the JSON.
    pub label: String,
    /// Its estimates (the `incline estimate` columns).
    pub file: std::path::PathBuf,
}

impl std::str::FromStr for Baseline {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (label, file) = match s.split_once('=') {
            Some((l, f)) if !l.is_empty() && !f.is_empty() => (l.to_string(), f.to_string()),
            Some(_) => return Err(format!("`{s}`: expected LABEL=FILE")),
            None => (
                Path::new(s)
                    .file_stem()
                    .map(|x| x.to_string_lossy().into_owned())
                    .unwrap_or_else(|| s.to_string()),
                s.to_string(),
            ),
        };
        Ok(Baseline {
            label,
            file: file.into(),
        })
    }
}

/// Pair estimate rows with reference rows: by position when the times
/// agree, else one pair per reference row, with the estimate row nearest in
/// time when it is within half the estimates' median step (a reference that
/// covers only part of the recording, with gaps where it was not valid, is
/// scored on its own rows only, as the BROAD score is defined).
fn pair_rows(est: &[EstRow], truth: &[TruthRow]) -> Vec<(usize, usize)> {
    if est.len() == truth.len()
        && est
            .iter()
            .zip(truth)
            .all(|(e, t)| (e.t - t.t).abs() < 1e-3 || !(e.t.is_finite() && t.t.is_finite()))
    {
        return (0..est.len()).map(|i| (i, i)).collect();
    }
    let mut steps: Vec<f64> = est
        .windows(2)
        .map(|w| w[1].t - w[0].t)
        .filter(|d| d.is_finite() && *d > 0.0)
        .collect();
    let tol = if steps.is_empty() {
        1e-3
    } else {
        let mid = steps.len() / 2;
        let (_, m, _) = steps.select_nth_unstable_by(mid, f64::total_cmp);
        (0.5 * *m).max(1e-6)
    };
    let mut i = 0usize;
    let mut out = Vec::new();
    for (j, tr) in truth.iter().enumerate() {
        if !tr.t.is_finite() {
            continue;
        }
        while i + 1 < est.len() && (est[i + 1].t - tr.t).abs() <= (est[i].t - tr.t).abs() {
            i += 1;
        }
        if !est.is_empty() && (est[i].t - tr.t).abs() <= tol {
            out.push((i, j));
        }
    }
    out
}

/// Tilt error (deg) of one estimate row against one reference row.
fn tilt_err(e: &EstRow, tr: &TruthRow) -> f64 {
    let nu = (tr.up[0].powi(2) + tr.up[1].powi(2) + tr.up[2].powi(2)).sqrt();
    let ne = (e.up[0].powi(2) + e.up[1].powi(2) + e.up[2].powi(2)).sqrt();
    ((e.up[0] * tr.up[0] + e.up[1] * tr.up[1] + e.up[2] * tr.up[2]) / (ne * nu))
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// Run `incline evaluate`: JSON on stdout; with `table` (or baselines) a
/// Markdown comparison table after it.
pub fn run(
    est_path: &Path,
    truth_path: &Path,
    plot: Option<&Path>,
    axis: Axis,
    baselines: &[Baseline],
    table: bool,
) -> Result<()> {
    let est = read_estimates(est_path)?;
    let truth = read_truth(truth_path)?;
    let pairs = pair_rows(&est, &truth);
    if pairs.is_empty() {
        bail!("no estimate row matches a reference row in time");
    }
    let report = score(&est, &truth, &pairs, axis);
    let mut others = Vec::new();
    let mut reports = Vec::new();
    for b in baselines {
        let e = read_estimates(&b.file).with_context(|| format!("baseline `{}`", b.label))?;
        let p = pair_rows(&e, &truth);
        if p.is_empty() {
            bail!(
                "baseline `{}` ({}): no row matches a reference row in time",
                b.label,
                b.file.display()
            );
        }
        let r = score(&e, &truth, &p, axis);
        reports.push(BaselineReport {
            label: b.label.clone(),
            file: b.file.display().to_string(),
            samples: r.samples,
            rms_incl_deg: r.rms_incl_deg,
            rms_tilt_deg: r.rms_tilt_deg,
            mean_incl_error_deg: r.mean_incl_error_deg,
            max_abs_incl_error_deg: r.max_abs_incl_error_deg,
            p95_abs_incl_error_deg: r.p95_abs_incl_error_deg,
        });
        others.push((b.label.clone(), e, p));
    }
    if let Some(p) = plot {
        let svg = plot_svg(&est, &truth, &pairs, axis.index(), &others);
        std::fs::write(p, svg).with_context(|| format!("writing {}", p.display()))?;
    }
    let full = FullReport {
        ours: report,
        baselines: reports,
    };
    println!("{}", serde_json::to_string(&full)?);
    if table || !baselines.is_empty() {
        let trial = truth_path
            .file_name()
            .map(|f| {
                f.to_string_lossy()
                    .trim_end_matches(".truth.csv")
                    .to_string()
            })
            .unwrap_or_default();
        print!("{}", comparison_table(&trial, &full));
    }
    Ok(())
}

/// The Markdown table: one row per estimate (ours first), RMS tilt and
/// inclination error and their ratio to ours.
fn comparison_table(trial: &str, r: &FullReport) -> String {
    let mut s = format!(
        "\n| trial | estimate | samples | rms tilt (deg) | rms incl (deg) | p95 abs incl (deg) | tilt / ours |\n|---|---|---|---|---|---|---|\n| {trial} | ours | {} | {:.3} | {:.3} | {:.3} | 1.000 |\n",
        r.ours.samples, r.ours.rms_tilt_deg, r.ours.rms_incl_deg, r.ours.p95_abs_incl_error_deg
    );
    for b in &r.baselines {
        let ratio = if r.ours.rms_tilt_deg > 0.0 {
            format!("{:.3}", b.rms_tilt_deg / r.ours.rms_tilt_deg)
        } else {
            "-".into()
        };
        s.push_str(&format!(
            "| {trial} | {} | {} | {:.3} | {:.3} | {:.3} | {ratio} |\n",
            b.label, b.samples, b.rms_tilt_deg, b.rms_incl_deg, b.p95_abs_incl_error_deg
        ));
    }
    s
}

/// The error figures of one estimate file against the reference.
fn score(est: &[EstRow], truth: &[TruthRow], pairs: &[(usize, usize)], axis: Axis) -> Report {
    let k = axis.index();
    let mut se = 0.0;
    let mut st = 0.0;
    let mut sum = 0.0;
    let mut abs_errs = Vec::with_capacity(pairs.len());
    let mut has_offset = true;
    let mut ob = [0.0f64; 3];
    let mut worst = 0.0f64;
    let mut series = Vec::new();
    let stride = (pairs.len() / 200).max(1);
    for (n, &(i, j)) in pairs.iter().enumerate() {
        let e = &est[i];
        let tr = &truth[j];
        let nu = (tr.up[0].powi(2) + tr.up[1].powi(2) + tr.up[2].powi(2)).sqrt();
        let ti = (tr.up[k] / nu).clamp(-1.0, 1.0).acos().to_degrees();
        let d = e.incl - ti;
        se += d * d;
        sum += d;
        abs_errs.push(d.abs());
        st += tilt_err(e, tr).powi(2);
        match tr.offset {
            Some(b) => {
                let err = [e.b[0] - b[0], e.b[1] - b[1], e.b[2] - b[2]];
                for a in 0..3 {
                    ob[a] += err[a] * err[a];
                    worst = worst.max(err[a].abs() / (3.0 * e.sb[a] + 0.05));
                }
                if n % stride == 0 || n + 1 == pairs.len() {
                    series.push(OffsetPoint {
                        t: e.t,
                        error_mps2: err,
                        sd_mps2: e.sb,
                    });
                }
            }
            None => has_offset = false,
        }
    }
    let m = pairs.len() as f64;
    abs_errs.sort_by(f64::total_cmp);
    let offset = has_offset.then(|| {
        let (i, j) = pairs[pairs.len() - 1];
        let b = truth[j].offset.unwrap_or([0.0; 3]);
        OffsetReport {
            final_error_mps2: [est[i].b[0] - b[0], est[i].b[1] - b[1], est[i].b[2] - b[2]],
            final_sd_mps2: est[i].sb,
            rms_error_mps2: [(ob[0] / m).sqrt(), (ob[1] / m).sqrt(), (ob[2] / m).sqrt()],
            worst_error_over_3sd_plus_0_05: worst,
            honest: worst <= 1.0,
            error_over_time: series,
        }
    });
    Report {
        samples: pairs.len(),
        rms_incl_deg: (se / m).sqrt(),
        rms_tilt_deg: (st / m).sqrt(),
        mean_incl_error_deg: sum / m,
        max_abs_incl_error_deg: abs_errs.last().copied().unwrap_or(0.0),
        p95_abs_incl_error_deg: abs_errs
            [((abs_errs.len() as f64 * 0.95) as usize).min(abs_errs.len() - 1)],
        offset,
    }
}

/// An estimate file beside ours in the plot: label, rows, pairs.
type Other = (String, Vec<EstRow>, Vec<(usize, usize)>);

/// A three-panel SVG: inclination estimate vs truth; tilt error over time,
/// ours and every baseline; offset error per axis with its +-3 sd band
/// (when the reference has the offset).
fn plot_svg(
    est: &[EstRow],
    truth: &[TruthRow],
    pairs: &[(usize, usize)],
    k: usize,
    others: &[Other],
) -> String {
    let (w, h, pad) = (1000.0, 300.0, 50.0);
    let n = pairs.len();
    let stride = (n / 2000).max(1);
    let idx: Vec<usize> = (0..n).step_by(stride).collect();
    let t0 = est[pairs[0].0].t;
    let t1 = est[pairs[n - 1].0].t.max(t0 + 1e-9);
    let x = |t: f64| pad + (t - t0) / (t1 - t0) * (w - 2.0 * pad);
    let mut s = format!(
        "<svg xmlns='http://www.w3.org/2000/svg' width='{w}' height='{}' font-family='sans-serif' font-size='12'>\n<rect width='100%' height='100%' fill='white'/>\n",
        3.0 * h + 40.0
    );
    let panel = |s: &mut String,
                 y0: f64,
                 title: &str,
                 lines: &[(&str, Vec<(f64, f64)>)],
                 lo: f64,
                 hi: f64,
                 bands: bool| {
        let hi = if hi > lo { hi } else { lo + 1.0 };
        let y = |v: f64| y0 + h - pad - (v - lo) / (hi - lo) * (h - 2.0 * pad);
        s.push_str(&format!(
            "<text x='{pad}' y='{}'>{title}</text>\n<rect x='{pad}' y='{}' width='{}' height='{}' fill='none' stroke='#888'/>\n",
            y0 + 20.0,
            y0 + pad,
            w - 2.0 * pad,
            h - 2.0 * pad
        ));
        for (frac, lbl) in [(0.0, lo), (0.5, 0.5 * (lo + hi)), (1.0, hi)] {
            let yy = y0 + h - pad - frac * (h - 2.0 * pad);
            s.push_str(&format!("<text x='5' y='{yy:.1}'>{lbl:.2}</text>\n"));
        }
        s.push_str(&format!(
            "<text x='{pad}' y='{:.1}'>t = {t0:.1} s</text><text x='{:.1}' y='{:.1}' text-anchor='end'>{t1:.1} s</text>\n",
            y0 + h - pad + 15.0,
            w - pad,
            y0 + h - pad + 15.0
        ));
        for (li, (color, pts)) in lines.iter().enumerate() {
            let mut d = String::new();
            for (i, (t, v)) in pts.iter().enumerate() {
                if v.is_finite() {
                    d.push_str(&format!(
                        "{}{:.1},{:.1} ",
                        if i == 0 { "M" } else { "L" },
                        x(*t),
                        y(*v)
                    ));
                }
            }
            // The offset panel: every second and third line is a sd band.
            let dash = if bands && li % 3 != 0 {
                " stroke-dasharray='4,3'"
            } else {
                ""
            };
            s.push_str(&format!(
                "<path d='{d}' fill='none' stroke='{color}' stroke-width='1'{dash}/>\n"
            ));
        }
    };
    let est_l: Vec<(f64, f64)> = idx
        .iter()
        .map(|&i| (est[pairs[i].0].t, est[pairs[i].0].incl))
        .collect();
    let tru_l: Vec<(f64, f64)> = idx
        .iter()
        .map(|&i| {
            let u = truth[pairs[i].1].up;
            (est[pairs[i].0].t, u[k].clamp(-1.0, 1.0).acos().to_degrees())
        })
        .collect();
    let (lo, hi) = est_l
        .iter()
        .chain(&tru_l)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (_, v)| {
            (a.min(*v), b.max(*v))
        });
    panel(
        &mut s,
        0.0,
        "inclination, deg: estimate (blue) and truth (black)",
        &[("#000", tru_l), ("#1f77b4", est_l)],
        lo.min(0.0),
        hi,
        false,
    );
    // Tilt error over time: ours and each baseline, on a common time axis
    // (each file's rows paired with the reference on their own).
    {
        let colors = [
            "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2",
        ];
        let series = |e: &[EstRow], p: &[(usize, usize)]| -> Vec<(f64, f64)> {
            let stride = (p.len() / 2000).max(1);
            p.iter()
                .step_by(stride)
                .map(|&(i, j)| (e[i].t, tilt_err(&e[i], &truth[j])))
                .filter(|(t, _)| *t >= t0 && *t <= t1)
                .collect()
        };
        let mut lines: Vec<(&str, Vec<(f64, f64)>)> = vec![("#1f77b4", series(est, pairs))];
        let mut title = String::from("tilt error, deg: ours (blue)");
        for (n, (label, e, p)) in others.iter().enumerate() {
            let c = colors[n % colors.len()];
            lines.push((c, series(e, p)));
            title.push_str(&format!(", {label} ({c})"));
        }
        let hi = lines
            .iter()
            .flat_map(|(_, v)| v.iter().map(|(_, y)| *y))
            .filter(|v| v.is_finite())
            .fold(0.0f64, f64::max);
        panel(&mut s, h + 20.0, &title, &lines, 0.0, hi, false);
    }
    if truth.iter().all(|t| t.offset.is_some()) {
        let colors = ["#d62728", "#2ca02c", "#9467bd"];
        let mut lines: Vec<(&str, Vec<(f64, f64)>)> = Vec::new();
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for (a, color) in colors.iter().enumerate() {
            let err: Vec<(f64, f64)> = idx
                .iter()
                .map(|&i| {
                    let e = &est[pairs[i].0];
                    (
                        e.t,
                        e.b[a] - truth[pairs[i].1].offset.unwrap_or([0.0; 3])[a],
                    )
                })
                .collect();
            let band: Vec<(f64, f64)> = idx
                .iter()
                .map(|&i| (est[pairs[i].0].t, 3.0 * est[pairs[i].0].sb[a]))
                .collect();
            for (_, v) in err.iter().chain(&band) {
                lo = lo.min(*v).min(-v.abs());
                hi = hi.max(*v);
            }
            let neg: Vec<(f64, f64)> = band.iter().map(|(t, v)| (*t, -v)).collect();
            lines.push((color, err));
            lines.push((color, band));
            lines.push((color, neg));
        }
        let lim = hi.max(-lo).min(3.0);
        panel(
            &mut s,
            2.0 * h + 40.0,
            "offset error, m/s^2 (x red, y green, z purple) with +-3 sd (thin)",
            &lines,
            -lim,
            lim,
            true,
        );
    }
    s.push_str("</svg>\n");
    s
}
