//! Test fixture: a stand-in acquisition process that publishes `RawSample`s
//! over the station's real shared memory, paced by a WaitSet interval (no
//! sleeps). The integration tests in `tests/` start it as a child process.
//!
//! ```text
//! incline-ipc-probe publish <sensor> <count> <rate_hz>   # rate 0: as fast as possible
//! incline-ipc-probe publish-forever <sensor> <rate_hz>   # until SIGINT/SIGTERM/SIGKILL
//! ```
//!
//! The station comes from `INCLINE_STATION_PREFIX` (see `Station::from_env`).
//! Prints `ready` on stdout once its publisher exists, and `sent <n>` when it
//! is done. `publish` ends with an end-of-stream marker (seq = count) and
//! then keeps its publisher until its stdin closes: a subscriber maps a
//! publisher's shared memory only when it next receives, so a publisher that
//! exits at once can take unreceived samples with it (iceoryx2 0.10).
//! Exit codes: 0 clean (finished or SIGINT/SIGTERM), 1 usage, 2 runtime.

use std::io::Write as _;
use std::process::ExitCode;
use std::time::Duration;

use incline_ipc::{
    install_termination_handler, monotonic_ns, EventLoop, Flow, LoopExit, RawPublisher, Station,
};
use incline_layout::{raw_flags, RawSample};

struct Args {
    sensor: String,
    count: Option<u64>,
    rate_hz: f64,
}

fn parse(mut argv: impl Iterator<Item = String>) -> Result<Args, String> {
    let usage = "usage: incline-ipc-probe publish <sensor> <count> <rate_hz> | publish-forever <sensor> <rate_hz>";
    let role = argv.next().ok_or(usage)?;
    let sensor = argv.next().ok_or(usage)?;
    let count = match role.as_str() {
        "publish" => Some(
            argv.next()
                .ok_or(usage)?
                .parse::<u64>()
                .map_err(|e| format!("count: {e}"))?,
        ),
        "publish-forever" => None,
        _ => return Err(usage.to_owned()),
    };
    let rate_hz = argv
        .next()
        .ok_or(usage)?
        .parse::<f64>()
        .map_err(|e| format!("rate_hz: {e}"))?;
    if !(rate_hz >= 0.0 && rate_hz.is_finite()) || (count.is_none() && rate_hz == 0.0) {
        return Err(format!("bad rate {rate_hz}"));
    }
    Ok(Args {
        sensor,
        count,
        rate_hz,
    })
}

fn sample(seq: u64, rate_hz: f64) -> RawSample {
    let t = if rate_hz > 0.0 {
        seq as f64 / rate_hz
    } else {
        0.0
    };
    RawSample {
        sensor_id: 7,
        flags: raw_flags::SIMULATED,
        seq,
        device_counter: seq,
        device_time_s: t,
        host_recv_ns: monotonic_ns(),
        acq_send_ns: 0,
        acc_mps2: [0.1, -0.2, 9.81],
        gyr_radps: [0.0; 3],
        temperature_c: 0.0,
    }
}

fn publish_one(publisher: &RawPublisher, value: RawSample) -> Result<(), String> {
    publisher
        .publish_with(value, |s| s.acq_send_ns = monotonic_ns())
        .map(|_| ())
        .map_err(|e| e.to_string())
}

fn run(args: Args) -> Result<u64, String> {
    // SIGTERM during set-up must end the run cleanly, not kill the process.
    install_termination_handler();
    let station = Station::from_env().map_err(|e| e.to_string())?;
    let node = station
        .create_node(&format!("probe/{}", args.sensor))
        .map_err(|e| e.to_string())?;
    let publisher = RawPublisher::open(&node, &args.sensor).map_err(|e| e.to_string())?;
    println!("ready");
    let _ = std::io::stdout().flush();

    let mut sent = 0u64;
    if args.rate_hz == 0.0 {
        let count = args.count.unwrap_or(0);
        while sent < count {
            publish_one(&publisher, sample(sent, 0.0))?;
            sent += 1;
        }
    } else {
        let period = Duration::from_secs_f64(1.0 / args.rate_hz);
        let mut failure = None;
        let mut lp = EventLoop::new();
        lp.every(period, |sent: &mut u64| {
            if args.count.is_some_and(|c| *sent >= c) {
                return Flow::Stop;
            }
            if let Err(e) = publish_one(&publisher, sample(*sent, args.rate_hz)) {
                failure = Some(e);
                return Flow::Stop;
            }
            *sent += 1;
            Flow::Continue
        });
        let exit = lp.run(&mut sent).map_err(|e| e.to_string())?;
        drop(lp);
        if let Some(e) = failure {
            return Err(e);
        }
        if exit == LoopExit::TerminationRequested {
            eprintln!("incline-ipc-probe: termination requested after {sent} samples");
        }
    }
    if let Some(count) = args.count {
        if sent == count {
            publish_one(&publisher, RawSample::end_of_stream(7, count))?;
        }
    }
    println!("sent {sent}");
    let _ = std::io::stdout().flush();
    if args.count.is_some() {
        // Linger until the parent closes our stdin (a blocking read, no
        // polling), so every subscriber has received before the publisher
        // and its shared memory go away.
        let _ = std::io::Read::read_to_end(&mut std::io::stdin(), &mut Vec::new());
    }
    drop(publisher);
    Ok(sent)
}

fn main() -> ExitCode {
    let args = match parse(std::env::args().skip(1)) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("incline-ipc-probe: {e}");
            return ExitCode::from(1);
        }
    };
    match run(args) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("incline-ipc-probe: {e}");
            ExitCode::from(2)
        }
    }
}
