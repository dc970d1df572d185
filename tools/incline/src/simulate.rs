//! `incline simulate`: the project's own simulator (incline-sim) on the
//! command line, writing recording + truth + meta in the layout of
//! ../shared/data/sim. Seeded and deterministic. Its flags
//! (`incline_acquire::simulate_args`) are those of a station's simulated
//! sensor too.

use anyhow::{Context, Result};
pub use incline_acquire::simulate_args::{config_from_args, scenario, segment, SimulateArgs};

/// Run `incline simulate`.
pub fn run(a: &SimulateArgs) -> Result<()> {
    let c = incline_acquire::simulate_args::config(a)?;
    let meta = incline_sim::write_trial(&c, &a.out, &a.name)
        .with_context(|| format!("writing {} in {}", a.name, a.out.display()))?;
    eprintln!(
        "{}: {} samples ({} dropped), rms free acc {:.3} m/s^2, inclination {:.1}-{:.1} deg",
        a.out.join(format!("{}.csv", a.name)).display(),
        meta.stats.samples,
        meta.stats.dropped,
        meta.stats.rms_free_acc,
        meta.stats.incl_range_deg[0],
        meta.stats.incl_range_deg[1]
    );
    Ok(())
}
