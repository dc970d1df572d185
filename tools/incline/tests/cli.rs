#![allow(clippy::unwrap_used)]
//! End-to-end tests of the `incline` binary: the interfaces users and
//! checks depend on (commands, flags, the output header), run as a real
//! process on real files.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_incline"))
}

fn data() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data");
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!("skipping: ../shared/data not found");
        None
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("incline-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run_ok(c: &mut Command) -> std::process::Output {
    let o = c.output().unwrap();
    assert!(
        o.status.success(),
        "{:?} failed: {}",
        c,
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

const HEADER: &str = "t,incl_deg,upx,upy,upz,bx,by,bz,sbx,sby,sbz";

#[test]
fn simulate_estimate_evaluate_round_trip_is_deterministic() {
    let d = tmp("round");
    for name in ["a", "b"] {
        run_ok(
            bin()
                .args([
                    "simulate",
                    "--scenario",
                    "crate",
                    "--segment",
                    "trunk",
                    "--duration",
                    "30",
                    "--seed",
                    "5",
                    "--offset",
                    "0.5,0,0",
                    "--name",
                    name,
                    "--out",
                ])
                .arg(&d),
        );
    }
    let a = std::fs::read(d.join("a.csv")).unwrap();
    assert_eq!(
        a,
        std::fs::read(d.join("b.csv")).unwrap(),
        "simulation is not deterministic"
    );
    assert!(d.join("a.truth.csv").is_file() && d.join("meta/a.json").is_file());
    let rows = a.iter().filter(|&&c| c == b'\n').count() - 1;
    for method in ["kalman", "smoother", "lowpass", "lowpass-causal"] {
        let out1 = d.join(format!("{method}1.csv"));
        let out2 = d.join(format!("{method}2.csv"));
        for o in [&out1, &out2] {
            run_ok(
                bin()
                    .arg("estimate")
                    .arg(d.join("a.csv"))
                    .arg("-o")
                    .arg(o)
                    .args(["--method", method]),
            );
        }
        let e1 = std::fs::read(&out1).unwrap();
        assert_eq!(
            e1,
            std::fs::read(&out2).unwrap(),
            "{method}: output differs between runs"
        );
        let text = String::from_utf8(e1).unwrap();
        assert!(text.starts_with(HEADER), "{method}: header {}", &text[..80]);
        assert_eq!(
            text.lines().count() - 1,
            rows,
            "{method}: one row per sample"
        );
        assert!(
            !text.contains("nan") && !text.contains("inf"),
            "{method}: non-finite output"
        );
        let ev = run_ok(
            bin()
                .arg("evaluate")
                .arg(&out1)
                .arg(d.join("a.truth.csv"))
                .arg("--plot")
                .arg(d.join("p.svg")),
        );
        let j: serde_json::Value = serde_json::from_slice(&ev.stdout).unwrap();
        let rms = j["rms_incl_deg"].as_f64().unwrap();
        assert!(rms.is_finite() && rms < 20.0, "{method}: rms {rms}");
        assert!(j["rms_tilt_deg"].as_f64().unwrap() >= 0.0);
        assert!(j["offset"]["final_error_mps2"].as_array().unwrap().len() == 3);
        assert!(std::fs::read_to_string(d.join("p.svg"))
            .unwrap()
            .starts_with("<svg"));
    }
}

#[test]
fn cwa_files_estimate_to_finite_rows() {
    let Some(data) = data() else { return };
    let d = tmp("cwa");
    for (file, n) in [("ax3_testfile.cwa", 17_400), ("ax6_testfile.cwa", 11_320)] {
        for method in ["kalman", "smoother"] {
            let out = d.join(format!("{file}.{method}.csv"));
            run_ok(
                bin()
                    .arg("estimate")
                    .arg(data.join("cwa").join(file))
                    .arg("-o")
                    .arg(&out)
                    .args(["--method", method]),
            );
            let text = std::fs::read_to_string(&out).unwrap();
            assert_eq!(text.lines().count() - 1, n, "{file}");
            for line in text.lines().skip(1) {
                for v in line.split(',') {
                    let x: f64 = v.parse().unwrap();
                    assert!(x.is_finite(), "{file} {method}: {line}");
                }
            }
        }
    }
}

#[test]
fn bad_params_name_the_key() {
    let d = tmp("params");
    run_ok(
        bin()
            .args(["simulate", "--duration", "5", "--name", "s", "--out"])
            .arg(&d),
    );
    let cases = [
        ("rate_sd_radps = -1.0\n", "rate_sd_radps"),
        ("[acceleration]\nfreq_hz = 0.0\n", "acceleration.freq_hz"),
        ("no_such_key = 1\n", "no_such_key"),
        ("[offset]\nprior_sd_mps2 = \"big\"\n", "prior_sd_mps2"),
    ];
    for (toml, key) in cases {
        let p = d.join("p.toml");
        std::fs::write(&p, toml).unwrap();
        let o = bin()
            .arg("estimate")
            .arg(d.join("s.csv"))
            .arg("-o")
            .arg(d.join("o.csv"))
            .arg("--params")
            .arg(&p)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(1), "{toml}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(key), "{toml}: {err}");
    }
    // The defaults printed by `incline params` are accepted back.
    let o = run_ok(bin().arg("params"));
    std::fs::write(d.join("defaults.toml"), &o.stdout).unwrap();
    run_ok(
        bin()
            .arg("estimate")
            .arg(d.join("s.csv"))
            .arg("-o")
            .arg(d.join("o.csv"))
            .arg("--params")
            .arg(d.join("defaults.toml")),
    );
}

#[test]
fn corrupt_rows_are_skipped_counted_and_nothing_is_nan() {
    let d = tmp("corrupt");
    let mut text = String::from("t,ax,ay,az\n");
    for i in 0..2000 {
        let t = i as f64 / 100.0;
        match i {
            100 => text.push_str("1.00,garbage,1,2\n"),
            200 => text.push_str("2.00,NaN,0,9.81\n"),
            300 => text.push_str("3.00,inf,-inf,9.81\n"),
            400 => text.push_str("4.00,1,2\n"),
            _ => text.push_str(&format!("{t:.2},{:.3},0.1,0.2\n", 9.81 * (t * 0.5).cos())),
        }
    }
    std::fs::write(d.join("c.csv"), text).unwrap();
    let o = run_ok(
        bin()
            .arg("estimate")
            .arg(d.join("c.csv"))
            .arg("-o")
            .arg(d.join("o.csv")),
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("2 rows skipped"), "{err}");
    assert!(err.contains("2 non-finite"), "{err}");
    let out = std::fs::read_to_string(d.join("o.csv")).unwrap();
    assert_eq!(out.lines().count() - 1, 1998);
    assert!(!out.contains("nan") && !out.contains("inf"));
}

#[test]
fn identify_writes_params_that_estimate_accepts() {
    let d = tmp("identify");
    run_ok(
        bin()
            .args(["simulate", "--duration", "60", "--name", "s", "--out"])
            .arg(&d),
    );
    run_ok(
        bin()
            .arg("identify")
            .arg(d.join("s.csv"))
            .arg(d.join("s.truth.csv"))
            .arg("-o")
            .arg(d.join("id.toml")),
    );
    let t = std::fs::read_to_string(d.join("id.toml")).unwrap();
    assert!(t.contains("[acceleration]"), "{t}");
    run_ok(
        bin()
            .arg("estimate")
            .arg(d.join("s.csv"))
            .arg("-o")
            .arg(d.join("o.csv"))
            .arg("--params")
            .arg(d.join("id.toml")),
    );
}

#[test]
fn bench_filter_prints_one_json_line_per_method() {
    let o = run_ok(bin().args(["bench", "filter", "--samples", "20000", "--repeat", "1"]));
    let text = String::from_utf8(o.stdout).unwrap();
    let methods: Vec<String> = text
        .lines()
        .map(|l| {
            let j: serde_json::Value = serde_json::from_str(l).unwrap();
            assert!(j["samples_per_s"].as_f64().unwrap() > 0.0);
            assert_eq!(j["samples"].as_u64(), Some(20000));
            j["method"].as_str().unwrap().to_string()
        })
        .collect();
    for m in ["kalman", "smoother", "lowpass", "lowpass-causal"] {
        assert!(methods.iter().any(|x| x == m), "{m} missing: {text}");
    }
}

fn json_lines(o: &std::process::Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn ordered_quantiles(j: &serde_json::Value) {
    let q = |k: &str| j[k].as_f64().unwrap();
    assert!(q("p50_us") > 0.0, "{j}");
    assert!(q("p50_us") <= q("p99_us"), "{j}");
    assert!(q("p99_us") <= q("p999_us"), "{j}");
    assert!(q("p999_us") <= q("max_us"), "{j}");
}

#[test]
fn bench_floor_measures_every_sample() {
    let o = run_ok(bin().args([
        "bench",
        "floor",
        "--sensors",
        "2",
        "--rate",
        "200",
        "--seconds",
        "1",
    ]));
    let lines = json_lines(&o);
    assert_eq!(lines.len(), 1, "{lines:?}");
    let j = &lines[0];
    assert_eq!(j["stage"], "machine_floor");
    assert_eq!(j["samples"].as_u64(), Some(400), "{j}");
    assert_eq!(j["lost"].as_u64(), Some(0), "{j}");
    assert!(j["cpu_percent"].as_f64().unwrap() > 0.0, "{j}");
    ordered_quantiles(j);
}

#[test]
fn bench_floor_refuses_a_rate_it_cannot_pace() {
    for rate in ["0", "-5", "inf"] {
        let o = bin()
            .args([
                "bench",
                "floor",
                &format!("--rate={rate}"),
                "--seconds",
                "1",
            ])
            .output()
            .unwrap();
        assert!(!o.status.success(), "--rate {rate} accepted");
        assert!(
            String::from_utf8_lossy(&o.stderr).contains("--rate"),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
}

#[test]
fn bench_pipeline_paced_reports_stages_floor_and_processes() {
    let o = run_ok(bin().args([
        "bench",
        "pipeline",
        "--sensors",
        "2",
        "--rate",
        "100",
        "--seconds",
        "2",
        "--floor-seconds",
        "1",
    ]));
    let lines = json_lines(&o);
    let stage = |name: &str| {
        lines
            .iter()
            .find(|j| j["stage"] == name)
            .unwrap_or_else(|| panic!("no {name} line: {lines:?}"))
    };
    for name in ["device_to_worker", "worker_to_publisher", "end_to_end"] {
        let j = stage(name);
        assert_eq!(j["samples"].as_u64(), Some(400), "{j}");
        assert_eq!(j["lost"].as_u64(), Some(0), "{j}");
        assert!(j["cpu_percent"].as_f64().unwrap() > 0.0, "{j}");
        ordered_quantiles(j);
    }
    let e = stage("end_to_end");
    for k in ["floor_p99_us", "p99_vs_floor", "cpu_vs_floor"] {
        assert!(e[k].as_f64().unwrap() > 0.0, "{k}: {e}");
    }
    assert_eq!(stage("machine_floor")["samples"].as_u64(), Some(200));
    for p in ["publisher", "worker/s0", "worker/s1", "acquire/s0-src"] {
        assert!(
            lines.iter().any(|j| j["process"] == p),
            "no process line {p}: {lines:?}"
        );
    }
}

#[test]
fn bench_pipeline_at_full_speed_counts_every_row() {
    let o = run_ok(bin().args([
        "bench",
        "pipeline",
        "--sensors",
        "2",
        "--rate",
        "max",
        "--seconds",
        "20",
    ]));
    let lines = json_lines(&o);
    let t = lines
        .iter()
        .find(|j| j.get("throughput_samples_per_s").is_some())
        .unwrap_or_else(|| panic!("no throughput line: {lines:?}"));
    assert_eq!(t["samples"].as_u64(), Some(4000), "{t}");
    assert_eq!(t["lost"].as_u64(), Some(0), "{t}");
    assert!(t["throughput_samples_per_s"].as_f64().unwrap() > 0.0, "{t}");
}

/// `incline estimate` streams: for every method, on a recording shorter
/// than one block, its output is byte for byte what one whole-recording run
/// of the filter gives (`incline_filter::estimate` and the shared row
/// formatter), gyro or not.
#[test]
fn streamed_and_blocked_estimates_equal_a_whole_recording_run() {
    let Some(data) = data() else { return };
    let d = tmp("whole");
    for file in ["sim/crate_trunk_p3.5_gyro.csv", "sim/crate_pelvis_p3.0.csv"] {
        let input = data.join(file);
        let bytes = std::fs::read(&input).unwrap();
        let (samples, _) = incline_devices::csv::decode(&bytes).unwrap();
        for method in ["kalman", "smoother", "lowpass", "lowpass-causal"] {
            let out = d.join(format!("{method}.csv"));
            run_ok(
                bin()
                    .arg("estimate")
                    .arg(&input)
                    .arg("-o")
                    .arg(&out)
                    .args(["--method", method]),
            );
            let m: incline_filter::Method = method.parse().unwrap();
            let est = incline_filter::estimate(&samples, &Default::default(), m).unwrap();
            let mut want = Vec::new();
            want.extend_from_slice(incline_devices::estimate_csv::HEADER.as_bytes());
            want.push(b'\n');
            for e in &est {
                incline_devices::estimate_csv::push_row(&mut want, e);
            }
            let got = std::fs::read(&out).unwrap();
            assert!(got == want, "{file} {method}: differs from the whole run");
        }
    }
}

/// Issue 10 finding 8: a directory, a 1-byte `.cwa` and a `.cwa` with a
/// header and no sample are bad input (exit 1) with the right words, for
/// `incline estimate` and for `incline replay` (before any process starts).
#[test]
fn bad_input_files_are_named_and_exit_1() {
    let d = tmp("badinput");
    let dir = d.join("adir.csv");
    std::fs::create_dir_all(&dir).unwrap();
    let one = d.join("one.cwa");
    std::fs::write(&one, b"M").unwrap();
    let out = d.join("o.csv");
    let check = |args: &[&std::ffi::OsStr], words: &[&str], not: &[&str]| {
        let o = bin().args(args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
        for w in words {
            assert!(err.contains(w), "{args:?}: {w:?} not in {err}");
        }
        for w in not {
            assert!(!err.contains(w), "{args:?}: {w:?} in {err}");
        }
    };
    let os = |s: &str| std::ffi::OsString::from(s);
    for (file, words, not) in [
        (&dir, vec!["is a directory"], vec!["no such file"]),
        (&one, vec![".cwa"], vec!["CSV"]),
    ] {
        check(
            &[
                os("estimate").as_os_str(),
                file.as_os_str(),
                os("-o").as_os_str(),
                out.as_os_str(),
            ],
            &words,
            &not,
        );
        check(
            &[
                os("replay").as_os_str(),
                file.as_os_str(),
                os("--segment").as_os_str(),
                os("trunk").as_os_str(),
                os("--out").as_os_str(),
                d.join("rec").as_os_str(),
            ],
            &words,
            &not,
        );
    }
    let Some(data) = data() else { return };
    let ax3 = std::fs::read(data.join("cwa/ax3_testfile.cwa")).unwrap();
    let head = d.join("head.cwa");
    std::fs::write(&head, &ax3[..1024]).unwrap();
    check(
        &[
            os("estimate").as_os_str(),
            head.as_os_str(),
            os("-o").as_os_str(),
            out.as_os_str(),
        ],
        &["no samples"],
        &["NaN"],
    );
}

#[test]
fn evaluate_compares_baselines_in_json_table_and_plot() {
    let d = tmp("baselines");
    run_ok(
        bin()
            .args([
                "simulate",
                "--scenario",
                "crate",
                "--segment",
                "pelvis",
                "--duration",
                "20",
                "--seed",
                "9",
                "--name",
                "a",
                "--out",
            ])
            .arg(&d),
    );
    for m in ["kalman", "lowpass-causal"] {
        run_ok(
            bin()
                .arg("estimate")
                .arg(d.join("a.csv"))
                .arg("-o")
                .arg(d.join(format!("{m}.csv")))
                .args(["--method", m]),
        );
    }
    // A reference with a gap and only part of the recording: scored on its
    // own rows.
    let truth = std::fs::read_to_string(d.join("a.truth.csv")).unwrap();
    let mut lines = truth.lines();
    let mut part = format!("{}\n", lines.next().unwrap());
    for (i, l) in lines.enumerate() {
        if (200..600).contains(&i) || (900..1500).contains(&i) {
            part.push_str(l);
            part.push('\n');
        }
    }
    std::fs::write(d.join("part.truth.csv"), part).unwrap();
    let lp = format!("lp={}", d.join("lowpass-causal.csv").display());
    let o = run_ok(
        bin()
            .arg("evaluate")
            .arg(d.join("kalman.csv"))
            .arg(d.join("part.truth.csv"))
            .args(["--baseline", &lp])
            .arg("--plot")
            .arg(d.join("p.svg")),
    );
    let text = String::from_utf8(o.stdout).unwrap();
    let mut it = text.lines();
    let j: serde_json::Value = serde_json::from_str(it.next().unwrap()).unwrap();
    assert_eq!(
        j["samples"].as_u64(),
        Some(1000),
        "one pair per reference row"
    );
    let ours = j["rms_tilt_deg"].as_f64().unwrap();
    let b = &j["baselines"][0];
    assert_eq!(b["label"], "lp");
    let theirs = b["rms_tilt_deg"].as_f64().unwrap();
    assert!(ours.is_finite() && theirs.is_finite() && ours != theirs);
    let table: Vec<&str> = it.filter(|l| l.starts_with("| part |")).collect();
    assert_eq!(table.len(), 2, "table rows");
    assert!(table[0].contains("| ours |") && table[1].contains("| lp |"));
    let ratio = format!("{:.3}", theirs / ours);
    assert!(table[1].ends_with(&format!("| {ratio} |")), "{}", table[1]);
    let svg = std::fs::read_to_string(d.join("p.svg")).unwrap();
    assert!(svg.contains("tilt error, deg: ours (blue), lp ("));
    // Without baselines or --table the output stays one JSON document.
    let o = run_ok(
        bin()
            .arg("evaluate")
            .arg(d.join("kalman.csv"))
            .arg(d.join("a.truth.csv")),
    );
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(j.get("baselines").is_none());
    // A malformed --baseline is refused and names the flag.
    let o = bin()
        .arg("evaluate")
        .arg(d.join("kalman.csv"))
        .arg(d.join("a.truth.csv"))
        .args(["--baseline", "x="])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--baseline"));
}

// `incline calibrate` on simulated daily life with gain, offset and
// temperature errors: one JSON object with the documented keys, the gain and
// offset recovered, the calibration error after below 2 mg; --table for
// people; `estimate --calibrate` writes the usual format.
#[test]
fn calibrate_recovers_gain_offset_and_temperature_drift() {
    let d = tmp("calibrate");
    run_ok(bin().args([
        "simulate",
        "--scenario",
        "adl",
        "--segment",
        "thigh",
        "--duration",
        "10800",
        "--rate",
        "50",
        "--seed",
        "7",
        "--offset",
        "0.3,-0.4,0.2",
        "--gain",
        "0.02,-0.015,0.01",
        "--offset-per-c",
        "0.01,-0.005,0.005",
        "--temp",
        "--temp-period",
        "7200",
        "--out",
        d.to_str().unwrap(),
        "--name",
        "c",
    ]));
    let params = d.join("g.toml");
    std::fs::write(&params, "gravity_mps2 = 9.81\n").unwrap();
    let rec = d.join("c.csv");
    let o = run_ok(bin().args([
        "calibrate",
        rec.to_str().unwrap(),
        "--params",
        params.to_str().unwrap(),
    ]));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for key in [
        "error_before_mg",
        "error_after_mg",
        "still_windows",
        "offset_mg",
        "offset_mg_sd",
        "gain",
        "gain_sd",
        "temp_coeff_mg_per_c",
        "temp_coeff_mg_per_c_sd",
        "coverage_g",
    ] {
        assert!(!j[key].is_null(), "{key} missing: {j}");
    }
    assert!(j["error_before_mg"].as_f64().unwrap() > 10.0, "{j}");
    assert!(j["error_after_mg"].as_f64().unwrap() < 2.0, "{j}");
    let truth_gain = [1.02, 0.985, 1.01];
    let truth_off = [0.3, -0.4, 0.2].map(|v: f64| v / 9.81 * 1000.0);
    for k in 0..3 {
        let g = j["gain"][k].as_f64().unwrap();
        let gs = j["gain_sd"][k].as_f64().unwrap();
        assert!((g - truth_gain[k]).abs() < 4.0 * gs + 1e-4, "gain {k}: {j}");
        let o = j["offset_mg"][k].as_f64().unwrap();
        let os = j["offset_mg_sd"][k].as_f64().unwrap();
        assert!((o - truth_off[k]).abs() < 4.0 * os + 0.1, "offset {k}: {j}");
    }
    let t = run_ok(bin().args([
        "calibrate",
        rec.to_str().unwrap(),
        "--params",
        params.to_str().unwrap(),
        "--table",
    ]));
    let text = String::from_utf8(t.stdout).unwrap();
    assert!(text.contains("calibration error: before"), "{text}");
    let out = d.join("e.csv");
    run_ok(bin().args([
        "estimate",
        rec.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--calibrate",
    ]));
    let est = std::fs::read_to_string(&out).unwrap();
    assert!(est.starts_with(HEADER));
    assert_eq!(est.lines().count(), 10800 * 50 + 1);
    let _ = std::fs::remove_dir_all(&d);
}

/// The README's Architecture section names every crate of the workspace
/// (`cargo metadata`), its service names are the ones `incline-layout`
/// defines, and it names no crate that does not exist.
#[test]
fn the_readme_architecture_matches_cargo_metadata() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let arch = readme
        .split("\n## Architecture\n")
        .nth(1)
        .and_then(|s| s.split("\n## ").next())
        .expect("an Architecture section");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args([
            "metadata",
            "--no-deps",
            "--format-version",
            "1",
            "--offline",
        ])
        .current_dir(&root)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let crates: Vec<String> = meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap().to_string())
        .collect();
    assert!(crates.len() >= 9, "{crates:?}");
    let words: std::collections::BTreeSet<&str> = arch
        .split(|c: char| !(c.is_ascii_alphanumeric() || c == '-'))
        .filter(|w| w.starts_with("incline-") || *w == "incline")
        .collect();
    for c in &crates {
        assert!(
            words.contains(c.as_str()),
            "the Architecture section does not name {c}"
        );
    }
    for w in words.iter().filter(|w| w.starts_with("incline-")) {
        assert!(
            crates.iter().any(|c| c == w),
            "the Architecture section names {w}, no such crate"
        );
    }
    for stream in ["raw", "estimate", "recorded", "resume"] {
        let name = format!(
            "incline/v{}/{stream}/",
            incline_layout::services::SERVICE_VERSION
        );
        assert!(
            arch.contains(&name),
            "no {name} in the Architecture section"
        );
    }
}
