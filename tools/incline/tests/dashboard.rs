//! The Grafana dashboard (`deploy/grafana/incline-station.json`) against the
//! metrics the station exports: every metric a panel or template variable
//! queries must be one `incline-telemetry` registers, every label it
//! filters or groups on must be one that metric carries, and the model must
//! hang together (datasource variable, `segment` variable, defined
//! variables only). With `promtool` on PATH (Debian package `prometheus`, as
//! in CI) every expression is also parsed as PromQL.
//!
//! `incline-telemetry` is not a dependency of this crate, so the exported
//! names and labels are read from its source (`shared/telemetry/src/lib.rs`):
//! each complete `"incline_..."` string literal outside the tests is a
//! metric name, the `&[...]` array that follows it its labels, and a name
//! passed to `HistogramOpts::new` is a histogram (exposed as `_bucket`,
//! `_sum` and `_count`).
//!
//! With `prometheus` on PATH (the same Debian package), a real Prometheus
//! server scrapes a running station through `deploy/prometheus.yml`, loads
//! `deploy/incline-alerts.yml`, and answers every dashboard query with
//! data.
#![allow(clippy::unwrap_used)]

use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod common;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn dashboard() -> Value {
    let path = repo().join("deploy/grafana/incline-station.json");
    let text = std::fs::read_to_string(&path).expect("read deploy/grafana/incline-station.json");
    serde_json::from_str(&text).expect("dashboard is JSON")
}

/// Labels Prometheus itself attaches at scrape time (`deploy/prometheus.yml`).
const TARGET_LABELS: [&str; 3] = ["job", "instance", "station"];

/// Exposed series names -> their labels, from the telemetry source.
fn exported() -> BTreeMap<String, BTreeSet<String>> {
    let path = repo().join("shared/telemetry/src/lib.rs");
    let src = std::fs::read_to_string(&path).expect("read shared/telemetry/src/lib.rs");
    let src = src.split("#[cfg(test)]").next().unwrap_or_default();
    let mut out = BTreeMap::new();
    let mut from = 0;
    while let Some(k) = src[from..].find("\"incline_") {
        let start = from + k + 1;
        let len = src[start..]
            .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
            .unwrap_or(src.len() - start);
        let name = &src[start..start + len];
        from = start + len;
        if !src[from..].starts_with('"') {
            continue; // not a whole name (a format string, a sample line)
        }
        let before = src[..start - 1].trim_end();
        let histogram = before.ends_with("HistogramOpts::new(");
        // Its labels: the first `&[...]` after the name.
        let rest = &src[from..];
        let labels: BTreeSet<String> = rest
            .find("&[")
            .and_then(|a| rest[a..].find(']').map(|b| &rest[a + 2..a + b]))
            .unwrap_or_default()
            .split(',')
            .map(|l| l.trim().trim_matches('"').to_string())
            .filter(|l| !l.is_empty())
            .chain(TARGET_LABELS.iter().map(|l| l.to_string()))
            .collect();
        if histogram {
            let mut bucket = labels.clone();
            bucket.insert("le".into());
            out.insert(format!("{name}_bucket"), bucket);
            out.insert(format!("{name}_sum"), labels.clone());
            out.insert(format!("{name}_count"), labels);
        } else {
            out.insert(name.to_string(), labels);
        }
    }
    out
}

/// Every PromQL string in the dashboard: panel and variable queries, with
/// where they were found.
fn queries(v: &Value, at: &str, out: &mut Vec<(String, String)>) {
    match v {
        Value::Object(m) => {
            let here = match m.get("title").and_then(Value::as_str) {
                Some(t) => format!("{at}/{t}"),
                None => at.to_string(),
            };
            let is_query_var = m.get("type").and_then(Value::as_str) == Some("query");
            for (k, x) in m {
                match (k.as_str(), x) {
                    ("expr", Value::String(s)) => out.push((here.clone(), s.clone())),
                    ("definition", Value::String(s)) if is_query_var => {
                        out.push((here.clone(), s.clone()))
                    }
                    ("query", Value::String(s)) if is_query_var => {
                        out.push((here.clone(), s.clone()))
                    }
                    _ => queries(x, &here, out),
                }
            }
        }
        Value::Array(a) => a.iter().for_each(|x| queries(x, at, out)),
        _ => {}
    }
}

fn all_queries() -> Vec<(String, String)> {
    let mut q = Vec::new();
    queries(&dashboard(), "", &mut q);
    q
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_' || c == ':'
}

/// A query's `incline_*` series with the label names each is filtered on,
/// and the label names of its `by (...)` clauses.
struct Parsed {
    series: Vec<(String, Vec<String>)>,
    grouping: Vec<String>,
}

fn parse(expr: &str) -> Parsed {
    let chars: Vec<char> = expr.chars().collect();
    let mut series = Vec::new();
    let mut grouping = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        if c == '"' {
            // A string (label value): skip it.
            i += 1;
            while i < chars.len() && chars[i] != '"' {
                i += if chars[i] == '\\' { 2 } else { 1 };
            }
            i += 1;
            continue;
        }
        if !is_ident(c) || c.is_ascii_digit() || (i > 0 && chars[i - 1] == '$') {
            i += 1;
            continue;
        }
        let start = i;
        while i < chars.len() && is_ident(chars[i]) {
            i += 1;
        }
        let word: String = chars[start..i].iter().collect();
        let mut j = i;
        while j < chars.len() && chars[j] == ' ' {
            j += 1;
        }
        if word.starts_with("incline_") {
            let mut labels = Vec::new();
            if chars.get(j) == Some(&'{') {
                let close = chars[j..]
                    .iter()
                    .position(|&c| c == '}')
                    .expect("selector closed");
                let inner: String = chars[j + 1..j + close].iter().collect();
                for matcher in split_outside_quotes(&inner) {
                    let name: String = matcher
                        .trim()
                        .chars()
                        .take_while(|&c| is_ident(c))
                        .collect();
                    if !name.is_empty() {
                        labels.push(name);
                    }
                }
                i = j + close + 1;
            }
            series.push((word, labels));
        } else if (word == "by" || word == "without") && chars.get(j) == Some(&'(') {
            let close = chars[j..]
                .iter()
                .position(|&c| c == ')')
                .expect("grouping closed");
            let inner: String = chars[j + 1..j + close].iter().collect();
            grouping.extend(
                inner
                    .split(',')
                    .map(|l| l.trim().to_string())
                    .filter(|l| !l.is_empty()),
            );
            i = j + close + 1;
        }
    }
    Parsed { series, grouping }
}

fn split_outside_quotes(s: &str) -> Vec<String> {
    let (mut parts, mut cur, mut quoted, mut escaped) = (Vec::new(), String::new(), false, false);
    for c in s.chars() {
        match c {
            _ if escaped => escaped = false,
            '\\' if quoted => escaped = true,
            '"' => quoted = !quoted,
            ',' if !quoted => {
                parts.push(std::mem::take(&mut cur));
                continue;
            }
            _ => {}
        }
        cur.push(c);
    }
    parts.push(cur);
    parts
}

#[test]
fn the_source_scan_finds_the_station_metrics() {
    let names = exported();
    for n in [
        "incline_samples_total",
        "incline_inclination_degrees",
        "incline_last_sequence",
        "incline_latency_seconds_bucket",
        "incline_latency_seconds_count",
    ] {
        assert!(names.contains_key(n), "{n} not found in {names:?}");
    }
    assert!(!names.contains_key("incline_latency_seconds"));
    let bucket = &names["incline_latency_seconds_bucket"];
    for l in ["segment", "stage", "le"] {
        assert!(bucket.contains(l), "{bucket:?}");
    }
    assert!(names["incline_samples_total"].contains("sensor"));
    assert!(!names["incline_samples_total"].contains("segment"));
}

#[test]
fn every_metric_in_the_dashboard_is_exported_with_its_labels() {
    let names = exported();
    let queries = all_queries();
    assert!(queries.len() >= 10, "only {} queries found", queries.len());
    let mut used = BTreeSet::new();
    for (at, expr) in &queries {
        let p = parse(expr);
        assert!(
            !p.series.is_empty(),
            "{at}: `{expr}` queries no incline_ metric"
        );
        let mut labels_here = BTreeSet::new();
        for (metric, filtered) in &p.series {
            let Some(labels) = names.get(metric) else {
                panic!("{at}: `{expr}` uses {metric}, which the station does not export (exported: {:?})", names.keys());
            };
            for l in filtered {
                assert!(
                    labels.contains(l),
                    "{at}: `{expr}` filters {metric} on label {l}, which it does not carry ({labels:?})"
                );
            }
            labels_here.extend(labels.iter().cloned());
            used.insert(metric.clone());
        }
        for l in &p.grouping {
            assert!(
                labels_here.contains(l),
                "{at}: `{expr}` groups by {l}, which none of its metrics carries"
            );
        }
    }
    // Each family the brief asks for is on the dashboard.
    for n in [
        "incline_inclination_degrees",
        "incline_offset_meters_per_second_squared",
        "incline_offset_sd_meters_per_second_squared",
        "incline_offset_health_mg",
        "incline_quasi_static_ratio",
        "incline_latency_seconds_bucket",
        "incline_samples_total",
        "incline_gaps_total",
        "incline_dropped_samples_total",
        "incline_process_restarts_total",
        "incline_last_sequence",
    ] {
        assert!(used.contains(n), "no panel shows {n}");
    }
}

#[test]
fn the_dashboard_model_hangs_together() {
    let d = dashboard();
    assert!(d["schemaVersion"].as_u64().is_some_and(|v| v >= 36));
    assert!(d["uid"].as_str().is_some_and(|u| !u.is_empty()));
    let vars = d["templating"]["list"].as_array().expect("templating.list");
    let var = |name: &str| {
        vars.iter()
            .find(|v| v["name"] == name)
            .unwrap_or_else(|| panic!("no template variable {name}"))
    };
    assert_eq!(var("DS_PROMETHEUS")["type"], "datasource");
    assert_eq!(var("DS_PROMETHEUS")["query"], "prometheus");
    assert_eq!(
        var("segment")["definition"],
        "label_values(incline_inclination_degrees, segment)"
    );
    let defined: BTreeSet<&str> = vars.iter().filter_map(|v| v["name"].as_str()).collect();

    let panels = d["panels"].as_array().expect("panels");
    let mut ids = BTreeSet::new();
    let mut targets = 0;
    for p in panels {
        let title = p["title"].as_str().unwrap_or("?");
        assert!(ids.insert(p["id"].as_u64()), "duplicate panel id: {title}");
        for k in ["x", "y", "w", "h"] {
            assert!(p["gridPos"][k].is_u64(), "{title}: gridPos.{k}");
        }
        if p["type"] == "row" {
            if let Some(r) = p["repeat"].as_str() {
                assert!(
                    defined.contains(r),
                    "row {title} repeats over undefined {r}"
                );
            }
            continue;
        }
        assert_eq!(p["datasource"]["uid"], "${DS_PROMETHEUS}", "{title}");
        let ts = p["targets"].as_array().expect("targets");
        assert!(!ts.is_empty(), "{title}: no targets");
        for t in ts {
            targets += 1;
            assert_eq!(t["datasource"]["uid"], "${DS_PROMETHEUS}", "{title}");
            assert!(t["expr"].is_string(), "{title}: target without expr");
        }
    }
    assert!(targets >= 10);
    for (at, expr) in all_queries() {
        for (k, _) in expr.match_indices('$') {
            let name: String = expr[k + 1..]
                .trim_start_matches('{')
                .chars()
                .take_while(|&c| is_ident(c))
                .collect();
            assert!(
                defined.contains(name.as_str()) || name.starts_with("__"),
                "{at}: `{expr}` uses undefined variable ${name}"
            );
        }
    }
}

#[test]
fn every_expression_is_promql() {
    if std::process::Command::new("promtool")
        .arg("--version")
        .output()
        .is_err()
    {
        eprintln!("promtool not on PATH (Debian package prometheus): PromQL syntax not checked");
        return;
    }
    let mut rules = String::from("groups:\n  - name: dashboard\n    rules:\n");
    for (k, (_, expr)) in all_queries().iter().enumerate() {
        if expr.starts_with("label_values(") {
            continue; // a Grafana function, not PromQL
        }
        let expr = expr.replace("$segment", ".*").replace("$sensor", ".*");
        let quoted = serde_json::to_string(&expr).expect("quote");
        rules.push_str(&format!(
            "      - record: dashboard:q{k}\n        expr: {quoted}\n"
        ));
    }
    let path = std::env::temp_dir().join(format!("incline-dashboard-{}.yml", std::process::id()));
    std::fs::write(&path, rules).expect("write rules");
    let out = std::process::Command::new("promtool")
        .args(["check", "rules"])
        .arg(&path)
        .output()
        .expect("promtool");
    let _ = std::fs::remove_file(&path);
    assert!(
        out.status.success(),
        "promtool check rules: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn url_encode(s: &str) -> String {
    s.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => {
                (b as char).to_string()
            }
            _ => format!("%{b:02X}"),
        })
        .collect()
}

/// Prometheus's HTTP API: the `data` of a successful answer.
fn prom_api(port: u16, path: &str) -> Result<Value, String> {
    let body = common::http_get(port, path).ok_or_else(|| format!("no answer to {path}"))?;
    let v: Value = serde_json::from_str(&body).map_err(|e| format!("{path}: {e}: {body}"))?;
    if v["status"] != "success" {
        return Err(format!("{path}: {v}"));
    }
    Ok(v["data"].clone())
}

fn query(port: u16, expr: &str) -> Result<Vec<Value>, String> {
    let data = prom_api(port, &format!("/api/v1/query?query={}", url_encode(expr)))?;
    Ok(data["result"].as_array().cloned().unwrap_or_default())
}

/// Kills the Prometheus server however the test ends.
struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn wait_until<T>(what: &str, limit: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let t = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(t.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(250));
    }
}

#[test]
fn a_real_prometheus_scrapes_the_station_and_answers_every_dashboard_query() {
    if Command::new("prometheus")
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_err()
    {
        println!("skipping: prometheus not found (Debian package prometheus)");
        return;
    }
    let d = common::tmp("prometheus");
    common::simulate(
        &d,
        incline_sim::Segment::Trunk,
        "trunk",
        300.0,
        [0.2, 0.0, 0.0],
    );
    let metrics_port = common::free_port();
    let name = common::unique("prom");
    let station = common::write_station(&d, &name, metrics_port, &[("trunk", "trunk")], "1");
    // Calibrating, so the calibration panels have data too.
    let text = std::fs::read_to_string(&station).unwrap();
    let text = text.replacen(
        "[[segment]]",
        "calibrate = true\ndevice_id = \"AX3 #42\"\n\n[[segment]]",
        1,
    );
    std::fs::write(&station, text).unwrap();
    let mut run = common::Running::start(&station, &d.join("state"), Duration::from_secs(180));

    // The shipped scrape configuration, pointed at this station, faster.
    let shipped = std::fs::read_to_string(repo().join("deploy/prometheus.yml")).unwrap();
    let config = shipped
        .replace("127.0.0.1:9464", &format!("127.0.0.1:{metrics_port}"))
        .replace("station: lab-1", &format!("station: {name}"))
        .replace("scrape_interval: 5s", "scrape_interval: 1s")
        .replace("evaluation_interval: 15s", "evaluation_interval: 1s");
    assert_ne!(config, shipped);
    std::fs::write(d.join("prometheus.yml"), config).unwrap();
    std::fs::copy(
        repo().join("deploy/incline-alerts.yml"),
        d.join("incline-alerts.yml"),
    )
    .unwrap();
    let port = common::free_port();
    let _server = Server(
        Command::new("prometheus")
            .arg(format!(
                "--config.file={}",
                d.join("prometheus.yml").display()
            ))
            .arg(format!("--storage.tsdb.path={}", d.join("tsdb").display()))
            .arg(format!("--web.listen-address=127.0.0.1:{port}"))
            .arg("--log.level=warn")
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap(),
    );

    // Scraped: the target is up, samples are counting.
    let limit = Duration::from_secs(90);
    wait_until("the station's target to be up", limit, || {
        let r = query(port, &format!("up{{job=\"incline\",station=\"{name}\"}}")).ok()?;
        (r.first()?["value"][1] == "1").then_some(())
    });
    wait_until("incline_samples_total to grow", limit, || {
        let r = query(
            port,
            "rate(incline_samples_total{sensor=\"trunk-dev\"}[5s])",
        )
        .ok()?;
        let v: f64 = r.first()?["value"][1].as_str()?.parse().ok()?;
        (v > 50.0).then_some(())
    });
    wait_until("the calibration to be scraped", limit, || {
        let r = query(
            port,
            "incline_calibration_windows{segment=\"trunk\",device=\"AX3 #42\",kind=\"closed\"}",
        )
        .ok()?;
        (!r.is_empty()).then_some(())
    });
    // A few more scrapes, so every rate() has two points in its window.
    std::thread::sleep(Duration::from_secs(6));

    // Every dashboard query, as Grafana sends it for this segment and
    // sensor: valid PromQL, and with data.
    let mut answered = 0;
    for (at, expr) in all_queries() {
        let e = expr
            .replace("$segment", "trunk")
            .replace("$sensor", "trunk-dev");
        let e = match e.strip_prefix("label_values(") {
            // A variable query: the series it lists values from.
            Some(inner) => inner.split(',').next().unwrap().trim().to_string(),
            None => e,
        };
        let r = query(port, &e).unwrap_or_else(|err| panic!("{at}: `{e}`: {err}"));
        assert!(!r.is_empty(), "{at}: `{e}` returned no series");
        answered += 1;
    }
    assert!(answered >= 10, "{answered} queries");

    // The alert rules load and evaluate without error.
    let rules = wait_until("the alert rules to be evaluated", limit, || {
        let data = prom_api(port, "/api/v1/rules").ok()?;
        let rules: Vec<Value> = data["groups"]
            .as_array()?
            .iter()
            .flat_map(|g| g["rules"].as_array().cloned().unwrap_or_default())
            .collect();
        (!rules.is_empty()
            && rules.iter().all(|r| {
                r["lastEvaluation"]
                    .as_str()
                    .is_some_and(|t| !t.starts_with("0001"))
            }))
        .then_some(rules)
    });
    for r in &rules {
        assert_eq!(r["health"], "ok", "rule {}: {r}", r["name"]);
    }
    let status = run.stop();
    assert!(status.success(), "incline run exited {status}");
}
