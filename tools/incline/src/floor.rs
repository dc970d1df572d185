//! `incline bench floor`: what this machine's wake-ups cost, measured the
//! way the station is built but with nothing else in it, so that the
//! station's latency and CPU can be read as ratios to it from one run.
//!
//! The same shape as the station at a paced rate: per sensor a *source*
//! process that sleeps until each sample is due, takes the monotonic time
//! and sends 8 bytes; a *relay* process (the worker's place) blocked in
//! `recv` that forwards them; one *sink* process (the publisher's place)
//! blocked in `recv` that takes the time again. Unix datagram sockets, no
//! shared memory, no filter, no iceoryx2: every figure of the station above
//! this floor is incline's own cost; the floor itself is the kernel's and
//! the machine's (on a virtual machine, a process woken after 10 ms of
//! sleep runs on cold caches and TLBs: tens of microseconds per wake-up
//! where a warm one costs 2).
//!
//! Each node reports on stdout, as one JSON line at its end, its CPU time
//! (and the sink its latencies); the parent collects them.

use anyhow::{bail, Context, Result};
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The end-of-stream marker a source sends last (never a time stamp).
const END: u64 = u64::MAX;

/// How long a relay or the sink waits for a datagram before giving up.
const SILENCE: Duration = Duration::from_secs(20);

/// A floor node's part.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Role {
    /// Paced sender (acquisition's place).
    Source,
    /// Forwarder (a worker's place).
    Relay,
    /// Receiver that measures (the publisher's place).
    Sink,
}

/// Arguments of one floor node (a hidden `incline bench floor-node`).
#[derive(Debug, clap::Args)]
pub struct NodeArgs {
    /// The node's part.
    #[arg(long, value_enum)]
    pub role: Role,
    /// Socket to bind (relay, sink).
    #[arg(long)]
    pub listen: Option<PathBuf>,
    /// Socket to send to (source, relay).
    #[arg(long)]
    pub to: Option<PathBuf>,
    /// Samples per second (source).
    #[arg(long, default_value_t = 100.0)]
    pub rate: f64,
    /// Seconds of samples (source).
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Delay before the first sample, µs (source): the phase of its clock.
    #[arg(long, default_value_t = 0)]
    pub phase_us: u64,
    /// End markers to wait for (sink: one per source).
    #[arg(long, default_value_t = 1)]
    pub sources: usize,
}

/// What the floor measured.
#[derive(Debug, Clone)]
pub struct Floor {
    /// Samples that reached the sink.
    pub samples: u64,
    /// Samples the sources sent.
    pub sent: u64,
    /// Source -> sink latency, µs: p50, p99, p99.9, max.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// 99.9th percentile, µs.
    pub p999_us: f64,
    /// Largest, µs.
    pub max_us: f64,
    /// CPU of every node over the wall time of the run, % of one core.
    pub cpu_percent: f64,
    /// The same per role (source, relay, sink), summed over the nodes.
    pub cpu_percent_by_role: serde_json::Map<String, serde_json::Value>,
}

impl Floor {
    /// The JSON line `incline bench` prints.
    pub fn to_json(&self, sensors: usize, rate: &str) -> serde_json::Value {
        serde_json::json!({
            "stage": "machine_floor",
            "sensors": sensors,
            "rate": rate,
            "samples": self.samples,
            "lost": self.sent.saturating_sub(self.samples),
            "p50_us": self.p50_us,
            "p99_us": self.p99_us,
            "p999_us": self.p999_us,
            "max_us": self.max_us,
            "cpu_percent": (self.cpu_percent * 100.0).round() / 100.0,
            "cpu_percent_by_role": self.cpu_percent_by_role,
        })
    }
}

fn need<'a>(p: &'a Option<PathBuf>, what: &str) -> Result<&'a Path> {
    p.as_deref()
        .ok_or_else(|| anyhow::anyhow!("floor node: --{what} is required for this role"))
}

fn own_cpu_s() -> f64 {
    incline_supervisor::supervisor::cpu_seconds(std::process::id()).unwrap_or(0.0)
}

fn bind(path: &Path) -> Result<UnixDatagram> {
    let s = UnixDatagram::bind(path).with_context(|| format!("binding {}", path.display()))?;
    s.set_read_timeout(Some(SILENCE))?;
    Ok(s)
}

fn connect(path: &Path) -> Result<UnixDatagram> {
    let s = UnixDatagram::unbound()?;
    s.connect(path)
        .with_context(|| format!("connecting to {}", path.display()))?;
    Ok(s)
}

fn recv_u64(s: &UnixDatagram) -> Result<u64> {
    let mut b = [0u8; 8];
    let n = s.recv(&mut b).context("waiting for a datagram")?;
    if n != 8 {
        bail!("a datagram of {n} bytes, not 8");
    }
    Ok(u64::from_le_bytes(b))
}

/// Runs one node (the hidden `incline bench floor-node`).
pub fn node(a: &NodeArgs) -> Result<()> {
    match a.role {
        Role::Source => {
            let to = connect(need(&a.to, "to")?)?;
            if !(a.rate.is_finite() && a.rate > 0.0) {
                bail!("--rate {}: give a positive rate", a.rate);
            }
            let n = (a.seconds * a.rate).round().max(0.0) as u64;
            let start = Instant::now() + Duration::from_micros(a.phase_us);
            for i in 0..n {
                let due = start + Duration::from_secs_f64(i as f64 / a.rate);
                let now = Instant::now();
                if due > now {
                    std::thread::sleep(due - now);
                }
                let t = incline_ipc::monotonic_ns();
                to.send(&t.to_le_bytes()).context("sending")?;
            }
            to.send(&END.to_le_bytes()).context("sending the end")?;
            println!(
                "{}",
                serde_json::json!({"role": "source", "sent": n, "cpu_s": own_cpu_s()})
            );
        }
        Role::Relay => {
            let rx = bind(need(&a.listen, "listen")?)?;
            let to = connect(need(&a.to, "to")?)?;
            loop {
                let v = recv_u64(&rx)?;
                to.send(&v.to_le_bytes()).context("forwarding")?;
                if v == END {
                    break;
                }
            }
            println!(
                "{}",
                serde_json::json!({"role": "relay", "cpu_s": own_cpu_s()})
            );
        }
        Role::Sink => {
            let rx = bind(need(&a.listen, "listen")?)?;
            let mut h = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
            let mut ends = 0;
            while ends < a.sources {
                let v = recv_u64(&rx)?;
                let now = incline_ipc::monotonic_ns();
                if v == END {
                    ends += 1;
                } else {
                    h.saturating_record(now.saturating_sub(v).max(1));
                }
            }
            let us = |v: u64| v as f64 / 1e3;
            println!(
                "{}",
                serde_json::json!({
                    "role": "sink",
                    "samples": h.len(),
                    "p50_us": us(h.value_at_quantile(0.5)),
                    "p99_us": us(h.value_at_quantile(0.99)),
                    "p999_us": us(h.value_at_quantile(0.999)),
                    "max_us": us(h.max()),
                    "cpu_s": own_cpu_s(),
                })
            );
        }
    }
    Ok(())
}

/// Kills what is left of the children when dropped (an error half-way).
struct Children(Vec<Child>);

impl Drop for Children {
    fn drop(&mut self) {
        for c in &mut self.0 {
            if matches!(c.try_wait(), Ok(None)) {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

fn wait_for_socket(path: &Path, child: &mut Child) -> Result<()> {
    let t = Instant::now();
    while !path.exists() {
        if let Ok(Some(st)) = child.try_wait() {
            bail!("floor node for {} exited early: {st}", path.display());
        }
        if t.elapsed() > Duration::from_secs(10) {
            bail!("floor node did not bind {} within 10 s", path.display());
        }
        // Start-up only, before anything is measured.
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

/// Measures the floor: `sensors` sources at `rate_hz` for `seconds`, each
/// through its own relay to one sink, with phases spread at random over
/// one sample period (independent device clocks).
pub fn measure(sensors: usize, rate_hz: f64, seconds: f64) -> Result<Floor> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        bail!("--rate {rate_hz}: give a positive rate in Hz");
    }
    if !(seconds.is_finite() && seconds > 0.0) {
        bail!("--seconds {seconds}: give a positive duration");
    }
    let exe = std::env::current_exe().context("finding the incline binary")?;
    let dir = crate::station::commands::temp_dir("floor")?;
    let sink_path = dir.join("sink");
    let node = |args: Vec<String>| -> Result<Child> {
        Command::new(&exe)
            .args(["bench", "floor-node"])
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .context("starting a floor node")
    };
    let p = |path: &Path| path.display().to_string();
    let started = Instant::now();
    let mut kids = Children(Vec::new());
    let mut sink = node(vec![
        "--role".into(),
        "sink".into(),
        "--listen".into(),
        p(&sink_path),
        "--sources".into(),
        sensors.to_string(),
    ])?;
    wait_for_socket(&sink_path, &mut sink)?;
    kids.0.push(sink);
    let mut rng = incline_sim::rng::Rng::new(0x00f1_00f1 ^ std::process::id() as u64);
    let period_us = (1e6 / rate_hz).max(1.0);
    for i in 0..sensors {
        let relay_path = dir.join(format!("relay{i}"));
        let mut relay = node(vec![
            "--role".into(),
            "relay".into(),
            "--listen".into(),
            p(&relay_path),
            "--to".into(),
            p(&sink_path),
        ])?;
        wait_for_socket(&relay_path, &mut relay)?;
        kids.0.push(relay);
        let phase_us = (rng.uniform() * period_us) as u64;
        kids.0.push(node(vec![
            "--role".into(),
            "source".into(),
            "--to".into(),
            p(&relay_path),
            "--rate".into(),
            rate_hz.to_string(),
            "--seconds".into(),
            seconds.to_string(),
            "--phase-us".into(),
            phase_us.to_string(),
        ])?);
    }
    let mut reports = Vec::new();
    // Taken one by one: on an error the rest stay in `kids` and are killed.
    while let Some(c) = kids.0.pop() {
        let out = c.wait_with_output().context("waiting for a floor node")?;
        if !out.status.success() {
            bail!("a floor node failed: {}", out.status);
        }
        let text = String::from_utf8_lossy(&out.stdout);
        let line = text.lines().last().unwrap_or_default();
        let v: serde_json::Value = serde_json::from_str(line)
            .with_context(|| format!("a floor node's report {line:?}"))?;
        reports.push(v);
    }
    let wall = started.elapsed().as_secs_f64();
    let _ = std::fs::remove_dir_all(&dir);
    let f = |v: &serde_json::Value, k: &str| v.get(k).and_then(|x| x.as_f64()).unwrap_or(0.0);
    let cpu: f64 = reports.iter().map(|r| f(r, "cpu_s")).sum();
    let mut by_role = serde_json::Map::new();
    for role in ["source", "relay", "sink"] {
        let c: f64 = reports
            .iter()
            .filter(|r| r.get("role").and_then(|x| x.as_str()) == Some(role))
            .map(|r| f(r, "cpu_s"))
            .sum();
        let pct = (10_000.0 * c / wall.max(1e-9)).round() / 100.0;
        by_role.insert(role.to_string(), pct.into());
    }
    let sent: f64 = reports.iter().map(|r| f(r, "sent")).sum();
    let sink = reports
        .iter()
        .find(|r| r.get("role").and_then(|x| x.as_str()) == Some("sink"))
        .ok_or_else(|| anyhow::anyhow!("the floor's sink reported nothing"))?;
    Ok(Floor {
        samples: f(sink, "samples") as u64,
        sent: sent as u64,
        p50_us: f(sink, "p50_us"),
        p99_us: f(sink, "p99_us"),
        p999_us: f(sink, "p999_us"),
        max_us: f(sink, "max_us"),
        cpu_percent: 100.0 * cpu / wall.max(1e-9),
        cpu_percent_by_role: by_role,
    })
}
