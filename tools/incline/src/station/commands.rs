//! `incline run`, `incline replay`, `incline demo` and `incline bench
//! pipeline`: the supervisor driven from a station file, from a list of
//! recordings, from the simulator, or as a measurement.

use anyhow::{bail, Context, Result};
use incline_ipc::{EstimateSubscriber, EventLoop, Flow, StopSignal, StreamEvent};
use incline_layout::{raw_flags, Estimate};
use incline_supervisor::config::{self, SensorSource, StationConfig};
use incline_supervisor::state;
use incline_supervisor::supervisor::{self, RunOptions};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

pub(crate) fn temp_dir(what: &str) -> Result<PathBuf> {
    let d = std::env::temp_dir().join(format!("incline-{what}-{}", std::process::id()));
    std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
    Ok(d)
}

/// Says what [`state::start_over`] did.
fn print_started_over(done: &state::StartedOver) {
    if let Some(dir) = &done.positions_removed {
        eprintln!(
            "incline: --fresh: removed the source positions in {}",
            dir.display()
        );
    }
    if let Some((_, to)) = &done.checkpoints_kept {
        eprintln!("incline: --fresh: checkpoints kept as {}", to.display());
    }
    print_kept(&done.recordings_kept);
}

/// Says which recordings were kept aside, and where.
fn print_kept(moved: &[(PathBuf, PathBuf)]) {
    for (from, to) in moved {
        eprintln!(
            "incline: {} existed: kept as {}",
            from.display(),
            to.display()
        );
    }
}

fn print_report(r: &supervisor::RunReport) {
    let restarts: u64 = r.restarts.values().sum();
    if restarts > 0 {
        eprintln!("incline: restarts: {:?}", r.restarts);
    }
    if !r.failed.is_empty() {
        eprintln!("incline: gave up on: {}", r.failed.join(", "));
    }
    if !r.files_left.is_empty() {
        eprintln!("incline: shared-memory files left: {:?}", r.files_left);
    }
}

/// `incline run station.toml`.
pub fn run_station(path: &Path, fresh: bool) -> Result<()> {
    let cfg = config::load(path)?;
    if fresh {
        print_started_over(&state::start_over(&cfg).context("--fresh")?);
    }
    eprintln!(
        "incline: station {:?}: {} sensors, {} segments, recordings in {}, /metrics on {}",
        cfg.name,
        cfg.sensors.len(),
        cfg.segments.len(),
        cfg.record_dir.display(),
        cfg.metrics
            .map(|m| m.to_string())
            .unwrap_or_else(|| "off".into())
    );
    let r = supervisor::run(&cfg, &RunOptions::default())?;
    print_report(&r);
    Ok(())
}

/// The device each replayed sensor's calibration is kept under: its file's
/// device id (else the sensor's name), with `@<sensor>` added where an
/// earlier sensor already has that calibration file (two files of one
/// device are calibrated apart, as `incline estimate --calibrate` does).
fn distinct_devices(sensors: &[(String, Option<String>)]) -> Vec<String> {
    let file = |d: &str| incline_process::checkpoint::calibration_path(Path::new(""), d);
    let mut files = std::collections::BTreeSet::new();
    sensors
        .iter()
        .map(|(name, id)| {
            let mut device = id.clone().unwrap_or_else(|| name.clone());
            if !files.insert(file(&device)) {
                device = format!("{device}@{name}");
                files.insert(file(&device));
            }
            device
        })
        .collect()
}

/// How `incline replay` runs (its flags beside the files and segments).
pub struct ReplayOptions {
    /// `max` or a factor of real time.
    pub speed: String,
    /// Also serve /metrics here.
    pub metrics: Option<std::net::SocketAddr>,
    /// How the recordings are kept.
    pub recording: incline_publisher::recording::RecordingOptions,
    /// Every file from its first sample.
    pub fresh: bool,
    /// Calibrate online in every worker, with these settings (`Some(None)`:
    /// the defaults).
    pub calibrate: Option<Option<PathBuf>>,
}

/// `incline replay FILE... --segment NAME,... --speed S --out DIR`.
pub fn replay(files: &[PathBuf], segments: &[String], out: &Path, o: ReplayOptions) -> Result<()> {
    let ReplayOptions {
        speed,
        metrics,
        recording,
        fresh,
        calibrate,
    } = o;
    let speed = speed.as_str();
    if let Some(Some(p)) = &calibrate {
        incline_worker::load_calibration_model(Some(p))?;
    }
    if files.len() != segments.len() {
        return Err(incline_process::config_err(anyhow::anyhow!(
            "{} files but {} segment names: give one --segment name per file (comma-separated)",
            files.len(),
            segments.len()
        )));
    }
    let pairs: Vec<(String, PathBuf)> = segments
        .iter()
        .cloned()
        .zip(files.iter().cloned())
        .collect();
    let state = temp_dir("replay")?;
    if fresh {
        state::forget_positions(&state).context("--fresh")?;
    }
    // A fresh state folder: no checkpoint to resume from, so the estimates
    // equal `incline estimate`'s.
    let speed: incline_acquire::Speed = speed
        .parse()
        .map_err(|e: String| incline_process::config_err(anyhow::anyhow!("--speed: {e}")))?;
    let cfg = config::file_station(
        format!("replay-{}", std::process::id()),
        &pairs,
        speed,
        state.clone(),
        out.to_path_buf(),
        metrics,
    )?;
    let mut cfg = cfg;
    cfg.recording = recording;
    if let Some(settings) = calibrate {
        // Each file is calibrated on its own (as `incline estimate
        // --calibrate` would): two files of one device (two days of it)
        // must not share a calibration file, so the second is keyed by
        // its sensor too.
        let found: Vec<(String, Option<String>)> = cfg
            .sensors
            .iter()
            .map(|s| {
                let id = match &s.source {
                    SensorSource::File { path, .. } => incline_devices::source::device_id(path),
                    _ => None,
                };
                (s.name.clone(), id)
            })
            .collect();
        for (s, device) in cfg.sensors.iter_mut().zip(distinct_devices(&found)) {
            s.calibration = Some(config::SensorCalibration {
                settings: settings.clone(),
                device,
                device_file: None,
            });
        }
    }
    // A replay makes new recordings: one already in DIR is kept aside, not
    // continued (its cursor belongs to another run).
    print_kept(&state::set_recordings_aside(&cfg)?);
    let opts = RunOptions {
        until_complete: true,
        ..Default::default()
    };
    let r = supervisor::run(&cfg, &opts);
    // The calibration lives in the replay's state folder, removed now: its
    // summary is said first (what `incline estimate --calibrate` prints).
    for g in &cfg.segments {
        let Some(c) = &cfg.sensors[g.sensor].calibration else {
            continue;
        };
        let path = supervisor::calibration_path(&cfg, &c.device);
        match incline_process::checkpoint::load_calibration(&path) {
            Ok(Some(f)) => eprintln!(
                "incline: {}: calibration {}",
                g.name,
                serde_json::to_string(&f.summary)?
            ),
            Ok(None) => eprintln!("incline: {}: no calibration was written", g.name),
            Err(e) => eprintln!("incline: {}: calibration unreadable: {e:#}", g.name),
        }
    }
    let _ = std::fs::remove_dir_all(&state);
    let r = r?;
    print_report(&r);
    if !r.completed {
        bail!("the replay did not complete");
    }
    for g in &cfg.segments {
        let paths = incline_publisher::recording::SegmentPaths {
            dir: out.to_path_buf(),
            segment: g.name.clone(),
            rotation: cfg.recording.rotation,
            compression: cfg.recording.compression,
        };
        let shown = match cfg.recording.rotation {
            incline_publisher::recording::Rotation::Never => paths.journal(None),
            _ => paths.folder(),
        };
        eprintln!("incline: {}", shown.display());
    }
    Ok(())
}

/// An observer's thread and the handle that stops it.
type ObserverThread = (std::thread::JoinHandle<()>, Option<incline_ipc::StopHandle>);

/// An observer of a running station's estimate streams (the demo's table,
/// the bench's probe): a thread with its own iceoryx2 node, subscribed
/// before acquisition starts (from the supervisor's `on_started`) and
/// stopped before the shutdown (`before_shutdown`), so that its node is gone
/// when the station's shared memory is removed.
#[derive(Clone, Default)]
pub(crate) struct Observer {
    slot: Arc<Mutex<Option<ObserverThread>>>,
}

impl Observer {
    /// Subscribe to `names` on a new thread and run `body` there with the
    /// subscribers and the stop signal its event loop must watch. Returns
    /// once subscribed (or after 10 s).
    pub(crate) fn start<F>(
        &self,
        station: &incline_ipc::Station,
        node: &'static str,
        names: Vec<String>,
        body: F,
    ) where
        F: FnOnce(&[EstimateSubscriber], &StopSignal) -> Result<()> + Send + 'static,
    {
        let (tx, rx) = std::sync::mpsc::channel();
        let station = station.clone();
        let h = std::thread::spawn(move || {
            let run = || -> Result<()> {
                let n = station.create_node(node)?;
                let stop = StopSignal::new()?;
                let subs: Vec<EstimateSubscriber> = names
                    .iter()
                    .map(|s| EstimateSubscriber::open(&n, s))
                    .collect::<Result<_, _>>()?;
                let _ = tx.send(stop.handle());
                body(&subs, &stop)
            };
            if let Err(e) = run() {
                eprintln!("incline: {node}: {e:#}");
            }
        });
        let handle = rx.recv_timeout(Duration::from_secs(10)).ok();
        if let Ok(mut g) = self.slot.lock() {
            *g = Some((h, handle));
        }
    }

    /// Stop the thread and wait for it.
    pub(crate) fn stop(&self) {
        if let Ok(mut g) = self.slot.lock() {
            if let Some((h, handle)) = g.take() {
                if let Some(hd) = handle {
                    hd.request_stop();
                }
                let _ = h.join();
            }
        }
    }
}

/// Latest estimate per segment, for the demo's table.
struct Latest {
    names: Vec<String>,
    last: Vec<Option<(Estimate, u64)>>,
}

fn print_table(subs: &[EstimateSubscriber], stop: &StopSignal, names: Vec<String>) -> Result<()> {
    let mut st = Latest {
        last: vec![None; names.len()],
        names,
    };
    let mut lp = EventLoop::new();
    lp.stop_on(stop);
    for (i, s) in subs.iter().enumerate() {
        lp.watch(s, None, move |st: &mut Latest, ev| {
            if let StreamEvent::Sample(e) = ev {
                if e.flags & raw_flags::NO_DATA == 0 {
                    st.last[i] = Some((*e, incline_ipc::monotonic_ns()));
                }
            }
            Flow::Continue
        });
    }
    lp.every(Duration::from_secs(1), |st: &mut Latest| {
        println!(
            "{:<8} {:>9} {:>26} {:>22} {:>11} {:>9}",
            "segment", "incl_deg", "offset m/s^2 (x,y,z)", "sd (x,y,z)", "latency_us", "t_s"
        );
        for (n, l) in st.names.iter().zip(&st.last) {
            match l {
                Some((e, recv)) => println!(
                    "{:<8} {:>9.2} {:>8.3},{:>7.3},{:>7.3}  {:>6.3},{:>6.3},{:>6.3} {:>11.1} {:>9.1}",
                    n,
                    e.incl_deg,
                    e.offset_mps2[0],
                    e.offset_mps2[1],
                    e.offset_mps2[2],
                    e.offset_sd_mps2[0],
                    e.offset_sd_mps2[1],
                    e.offset_sd_mps2[2],
                    recv.saturating_sub(e.host_recv_ns) as f64 / 1e3,
                    e.device_time_s
                ),
                None => println!("{n:<8} (waiting)"),
            }
        }
        println!();
        Flow::Continue
    });
    lp.run(&mut st)?;
    Ok(())
}

/// An `incline emulate` child of the demo, stopped on drop.
struct EmulatorChild(std::process::Child);

impl Drop for EmulatorChild {
    fn drop(&mut self) {
        incline_supervisor::guard::signal(self.0.id(), incline_supervisor::guard::Signal::TERM);
        let _ = self.0.wait();
    }
}

/// Starts `incline emulate <protocol> --pty --link <link> <args>` and waits
/// for its pty.
fn start_emulator(protocol: &str, link: &Path, args: &[&str]) -> Result<EmulatorChild> {
    use std::io::BufRead;
    let exe = std::env::current_exe().context("finding the incline binary")?;
    let mut child = std::process::Command::new(exe)
        .args(["emulate", protocol, "--pty", "--link"])
        .arg(link)
        .args(args)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .with_context(|| format!("starting the {protocol} emulator"))?;
    let Some(out) = child.stdout.take() else {
        bail!("the {protocol} emulator has no stdout");
    };
    let child = EmulatorChild(child);
    let mut line = String::new();
    std::io::BufReader::new(out)
        .read_line(&mut line)
        .with_context(|| format!("reading the {protocol} emulator's pty"))?;
    if !line.starts_with("/dev/") {
        bail!("the {protocol} emulator did not start (said {line:?})");
    }
    Ok(child)
}

/// `incline demo --emulated`: the station on three emulated serial devices
/// of one subject in daily life, over pseudo-terminals: an Xsens MTi (Xbus)
/// on the trunk, a Shimmer3 on the pelvis, a DIY line-protocol wearable on
/// the thigh; every device is configured by the station as a real one.
fn demo_emulated(seconds: Option<f64>, metrics: Option<std::net::SocketAddr>) -> Result<()> {
    let dir = temp_dir("demo")?;
    let devices = [
        ("trunk", "xbus", vec!["--segment", "trunk"], ""),
        (
            "pelvis",
            "shimmer",
            vec!["--segment", "pelvis", "--rate", "51.2"],
            "rate_hz = 51.2\n",
        ),
        (
            "thigh",
            "line",
            vec!["--segment", "thigh", "--rate", "100"],
            "rate_hz = 100.0\n",
        ),
    ];
    let mut children = Vec::new();
    let mut toml = format!(
        "[station]\nname = \"demo-{}\"\nstate_dir = \"state\"\nmetrics = \"{}\"\n\n",
        std::process::id(),
        metrics
            .map(|m| m.to_string())
            .unwrap_or_else(|| "off".into())
    );
    for (seg, protocol, args, extra) in &devices {
        let link = dir.join(format!("{seg}-{protocol}"));
        let mut a: Vec<&str> = args.clone();
        a.extend(["--scenario", "adl", "--seed", "2004"]);
        children.push(start_emulator(protocol, &link, &a)?);
        toml.push_str(&format!(
            "[[sensor]]\nname = \"{seg}-{protocol}\"\nkind = \"serial\"\nport = \"{}\"\nprotocol = \"{protocol}\"\n{extra}\n[[segment]]\nname = \"{seg}\"\nsensor = \"{seg}-{protocol}\"\n\n",
            link.display()
        ));
    }
    let station_file = dir.join("station.toml");
    std::fs::write(&station_file, toml)
        .with_context(|| format!("writing {}", station_file.display()))?;
    let cfg = config::load(&station_file)?;
    eprintln!(
        "incline demo: 3 emulated serial devices (trunk: Xsens MTi, pelvis: Shimmer3, thigh: line protocol) on ptys in {}; /metrics on {}; recordings in {}; Ctrl-C stops",
        dir.display(),
        metrics.map(|m| format!("http://{m}/metrics")).unwrap_or_else(|| "off".into()),
        cfg.record_dir.display()
    );
    let r = run_with_table(&cfg, seconds, false)?;
    drop(children);
    print_report(&r);
    eprintln!(
        "incline demo: recordings and raw device bytes kept in {}",
        cfg.state_dir.display()
    );
    Ok(())
}

/// Runs `cfg` with the live table, until `seconds` pass, Ctrl-C, or (with
/// `until_complete`) every recording ends.
fn run_with_table(
    cfg: &StationConfig,
    seconds: Option<f64>,
    until_complete: bool,
) -> Result<supervisor::RunReport> {
    let stop = Arc::new(AtomicBool::new(false));
    if let Some(s) = seconds {
        let st = stop.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_secs_f64(s));
            st.store(true, Ordering::Release);
        });
    }
    let table = Observer::default();
    let names: Vec<String> = cfg.segments.iter().map(|g| g.name.clone()).collect();
    let (t1, t2) = (table.clone(), table);
    let opts = RunOptions {
        until_complete,
        stop: Some(stop),
        quiet_children: false,
        on_started: Some(Arc::new(move |station: &incline_ipc::Station| {
            let names = names.clone();
            t1.start(station, "demo/table", names.clone(), move |subs, stop| {
                print_table(subs, stop, names)
            });
        })),
        before_shutdown: Some(Arc::new(move || t2.stop())),
        until_idle: false,
    };
    supervisor::run(cfg, &opts)
}

/// `incline demo`: three simulated wearables (trunk, pelvis, thigh) of one
/// subject in daily life, replayed in real time through the whole station
/// (`emulated`: as emulated serial devices on pseudo-terminals).
pub fn demo(
    seconds: Option<f64>,
    metrics: Option<std::net::SocketAddr>,
    minutes: f64,
    emulated: bool,
) -> Result<()> {
    if emulated {
        return demo_emulated(seconds, metrics);
    }
    let dir = temp_dir("demo")?;
    let mut files = Vec::new();
    for seg in ["trunk", "pelvis", "thigh"] {
        let c = incline_sim::SimConfig {
            scenario: incline_sim::Scenario::Adl,
            seg: match seg {
                "trunk" => incline_sim::Segment::Trunk,
                "pelvis" => incline_sim::Segment::Pelvis,
                _ => incline_sim::Segment::Thigh,
            },
            dur: minutes * 60.0,
            seed: 2004,
            offset: [0.3, -0.2, 0.25],
            ..Default::default()
        };
        incline_sim::write_trial(&c, &dir, seg)?;
        files.push((seg.to_string(), dir.join(format!("{seg}.csv"))));
    }
    let cfg = config::file_station(
        format!("demo-{}", std::process::id()),
        &files,
        incline_acquire::Speed::Factor(1.0),
        dir.join("state"),
        dir.join("recordings"),
        metrics,
    )?;
    eprintln!(
        "incline demo: 3 simulated wearables (trunk, pelvis, thigh), {minutes} min of daily life in real time; /metrics on {}; recordings in {}; Ctrl-C stops",
        metrics.map(|m| format!("http://{m}/metrics")).unwrap_or_else(|| "off".into()),
        cfg.record_dir.display()
    );
    let r = run_with_table(&cfg, seconds, true)?;
    print_report(&r);
    eprintln!(
        "incline demo: recordings kept in {}",
        cfg.record_dir.display()
    );
    Ok(())
}

/// `incline supervise SPEC.toml`: the processes the file lists, under the
/// station's supervision (its `[restart]` policy, state folder and lock),
/// until SIGINT/SIGTERM or, when none is left running, by itself; prints
/// the run's report (restarts, hangs, given up) as JSON on stdout.
pub fn supervise(spec: &Path) -> Result<()> {
    let text = std::fs::read_to_string(spec)
        .with_context(|| format!("reading {}", spec.display()))
        .map_err(incline_process::config_err)?;
    let f: SuperviseFile = toml::from_str(&text)
        .with_context(|| format!("in {}", spec.display()))
        .map_err(incline_process::config_err)?;
    config::key_name("name", &f.name).map_err(incline_process::config_err)?;
    if f.process.is_empty() {
        return Err(incline_process::config_err(anyhow::anyhow!(
            "{}: `process`: give at least one [[process]]",
            spec.display()
        )));
    }
    let mut names = std::collections::BTreeSet::new();
    for (i, p) in f.process.iter().enumerate() {
        // The name is its heartbeat and error files' name too.
        if p.name.is_empty() || !names.insert(p.name.as_str()) {
            return Err(incline_process::config_err(anyhow::anyhow!(
                "`process[{i}].name` = {:?}: give each process a name of its own",
                p.name
            )));
        }
        if let Some(j) = p.downstream.iter().find(|&&j| j >= f.process.len()) {
            return Err(incline_process::config_err(anyhow::anyhow!(
                "`process[{i}].downstream`: {j} is not a process index"
            )));
        }
    }
    let base = spec.parent().unwrap_or(Path::new("."));
    let state_dir = base.join(&f.state_dir);
    let cfg = StationConfig {
        name: f.name,
        record_dir: state_dir.join("recordings"),
        state_dir,
        metrics: None,
        restart: f.restart.resolve().map_err(incline_process::config_err)?,
        sensors: Vec::new(),
        segments: Vec::new(),
        recording: incline_publisher::recording::RecordingOptions::default(),
    };
    let opts = RunOptions {
        until_idle: true,
        ..Default::default()
    };
    let r = supervisor::run_specs(&cfg, f.process, &opts)?;
    println!(
        "{}",
        serde_json::json!({
            "restarts": r.restarts,
            "hangs": r.hangs,
            "failed": r.failed,
            "files_left": r.files_left,
        })
    );
    if !r.failed.is_empty() {
        bail!("given up on: {}", r.failed.join(", "));
    }
    Ok(())
}

/// What `incline supervise` reads.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct SuperviseFile {
    /// The station name (isolates its shared memory and lock).
    name: String,
    /// Its state folder (status.json, heartbeats), relative to the file.
    state_dir: PathBuf,
    /// As in a station file.
    #[serde(default)]
    restart: config::RestartSection,
    /// The processes, in any order (started by role).
    process: Vec<supervisor::ProcessSpec>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_files_of_one_device_are_calibrated_apart() {
        let s = |name: &str, id: Option<&str>| (name.to_string(), id.map(str::to_string));
        assert_eq!(
            distinct_devices(&[
                s("day1-src", Some("axivity-42")),
                s("day2-src", Some("axivity-42")),
                s("other-src", Some("axivity-7")),
                s("sim-src", None),
            ]),
            ["axivity-42", "axivity-42@day2-src", "axivity-7", "sim-src"]
        );
        // Ids that differ only where the file name replaces characters.
        assert_eq!(
            distinct_devices(&[s("a", Some("AX3 #1")), s("b", Some("AX3__1"))]),
            ["AX3 #1", "AX3__1@b"]
        );
    }
}
