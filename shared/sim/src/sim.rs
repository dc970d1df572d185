//! The streaming generator: kinematics -> specific force -> sensor errors,
//! one [`SimRow`] per recorded sample, plus running statistics.
//!
//! Per nominal sample `k` (`t = k / fs`):
//!
//! ```text
//! up   = R_mis · R_segᵀ · Z                      (unit, sensor frame)
//! a    = R_mis · R_segᵀ · a_world                (free acceleration, sensor frame)
//! y    = clip(a + g0·up + b(t) + v, ±sat)        (v ~ N(0, noise²) per axis)
//! b(t) = offset + drift·(1 - exp(-t/drift_tau)) + random walk (offset_rw·√dt·N per sample)
//! w    = R_mis · R_segᵀ · ω_world + gyro_bias + N(0, gyro_noise²)
//! ```
//!
//! `R_mis` maps segment-frame vectors to the sensor frame (`v_s = R_mis v_b`).
//! Samples inside a dropout gap are not produced at all (time jumps); the
//! truth rows are those of the produced samples, so the two files align.

use incline_filter::Sample;
use serde::{Deserialize, Serialize};

use crate::body::{Body, Geometry};
use crate::config::{Scenario, SimConfig, SimError};
use crate::math::{exp_so3, rad, M3, V3};
use crate::plan::adl::AdlPlan;
use crate::plan::crate_lift::CratePlan;
use crate::plan::{Activity, Planner};
use crate::rng::Rng;

/// One recorded sample with its ground truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimRow {
    /// What the device records (time, specific force, optional rate of turn).
    pub sample: Sample,
    /// True unit up vector (-g/|g|), sensor frame.
    pub up: [f64; 3],
    /// True accelerometer offset at this sample, m/s^2.
    pub offset: [f64; 3],
    /// True free acceleration of the sensor (noise-free), sensor frame, m/s^2:
    /// `acc = free_acc + g0·up + offset + noise` (before clipping).
    pub free_acc: [f64; 3],
    /// True angular velocity of the sensor, sensor frame, rad/s.
    pub ang_vel: [f64; 3],
    /// Some axis of `acc` was clipped at ±sat.
    pub saturated: bool,
    /// Temperature, degC, when the trial simulates one (`temp`).
    pub temp_c: Option<f64>,
}

/// Derived statistics of the recorded samples (the meta file's fields).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimStats {
    /// Recorded samples (rows).
    pub samples: u64,
    /// Samples lost in dropouts.
    pub dropped: u64,
    /// Fraction of recorded samples with at least one clipped axis.
    pub saturated_fraction: f64,
    /// RMS of |free acceleration| (noise-free), m/s^2.
    pub rms_free_acc: f64,
    /// RMS of the horizontal part of the free acceleration, m/s^2.
    pub rms_horiz_acc: f64,
    /// RMS of |angular velocity|, rad/s.
    pub rms_ang_vel: f64,
    /// Smallest and largest inclination (up vs sensor x), degrees.
    pub incl_range_deg: [f64; 2],
}

/// Settings plus derived statistics: the content of a trial's meta JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimMeta {
    /// The settings.
    #[serde(flatten)]
    pub config: SimConfig,
    /// Derived statistics.
    #[serde(flatten)]
    pub stats: SimStats,
    /// Sensor misalignment: `v_sensor = R_mis v_segment` (row-major).
    #[serde(rename = "R_mis")]
    pub r_mis: [[f64; 3]; 3],
    /// Daily-life bouts `[start, name, duration]` (adl only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub activities: Option<Vec<Activity>>,
}

#[derive(Debug, Clone)]
struct Acc {
    n: u64,
    dropped: u64,
    saturated: u64,
    s_free: f64,
    s_horiz: f64,
    s_w: f64,
    incl_min: f64,
    incl_max: f64,
}

/// The simulator: an iterator over the recorded samples of one trial.
///
/// Streams: memory does not grow with the duration (except the list of
/// daily-life bouts, one entry per bout).
#[derive(Debug, Clone)]
pub struct Simulation {
    cfg: SimConfig,
    planner: Planner,
    body: Body,
    geo: Geometry,
    horizon: f64,
    r_mis: M3,
    k: u64,
    n: u64,
    noise_rng: Rng,
    gaps: Vec<(f64, f64)>,
    gap_idx: usize,
    rw: V3,
    rw_step: f64,
    acc: Acc,
}

impl Simulation {
    /// Validate `cfg` and set up the trial.
    pub fn new(cfg: &SimConfig) -> Result<Simulation, SimError> {
        cfg.validate()?;
        let seg = cfg.seg.name();
        // The movement depends on the seed only (same subject for every
        // segment); the sensor's own errors also on the segment.
        let mut plan_rng = Rng::stream(cfg.seed, "plan");
        let geo = Geometry::random(&mut plan_rng);
        let planner = match cfg.scenario {
            Scenario::Crate => Planner::Crate(CratePlan::new(plan_rng, cfg.pace)),
            Scenario::Adl => Planner::Adl(AdlPlan::new(plan_rng, cfg.sway, cfg.start_hour)),
        };
        let body = Body::new(0.0, &planner.initial());

        let mut mis_rng = Rng::stream(cfg.seed, &format!("misalign:{seg}"));
        let m = rad(cfg.misalign);
        let rv = V3::new(
            m * mis_rng.normal(),
            m * mis_rng.normal(),
            m * mis_rng.normal(),
        );
        let r_mis = exp_so3(rv);

        let mut gap_rng = Rng::stream(cfg.seed, &format!("dropouts:{seg}"));
        let mut gaps: Vec<(f64, f64)> = (0..cfg.dropouts)
            .map(|_| {
                let s = gap_rng.range(0.0, cfg.dur);
                let l = gap_rng.range(cfg.dropout_min, cfg.dropout_max);
                (s, s + l)
            })
            .collect();
        gaps.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut merged: Vec<(f64, f64)> = Vec::with_capacity(gaps.len());
        for g in gaps {
            match merged.last_mut() {
                Some(last) if g.0 <= last.1 => last.1 = last.1.max(g.1),
                _ => merged.push(g),
            }
        }

        Ok(Simulation {
            cfg: cfg.clone(),
            planner,
            body,
            geo,
            horizon: 0.0,
            r_mis,
            k: 0,
            n: cfg.nominal_samples(),
            noise_rng: Rng::stream(cfg.seed, &format!("noise:{seg}")),
            gaps: merged,
            gap_idx: 0,
            rw: V3::zeros(),
            rw_step: cfg.offset_rw * (1.0 / cfg.fs).sqrt(),
            acc: Acc {
                n: 0,
                dropped: 0,
                saturated: 0,
                s_free: 0.0,
                s_horiz: 0.0,
                s_w: 0.0,
                incl_min: f64::INFINITY,
                incl_max: f64::NEG_INFINITY,
            },
        })
    }

    /// The settings.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// Sensor misalignment `R_mis` (`v_sensor = R_mis v_segment`).
    pub fn r_mis(&self) -> [[f64; 3]; 3] {
        let m = &self.r_mis;
        [0, 1, 2].map(|i| [m[(i, 0)], m[(i, 1)], m[(i, 2)]])
    }

    /// Dropout gaps `[start, end)` in s, sorted and merged.
    pub fn gaps(&self) -> &[(f64, f64)] {
        &self.gaps
    }

    /// Number of nominal samples (recorded + dropped).
    pub fn nominal_samples(&self) -> u64 {
        self.n
    }

    /// Daily-life bouts started before `dur` (the last one cut at `dur`);
    /// complete once the iterator is exhausted. Empty for crate lifting.
    pub fn activities(&self) -> Vec<Activity> {
        let dur = self.cfg.dur;
        self.planner
            .activities()
            .iter()
            .filter(|a| a.start < dur)
            .map(|a| Activity {
                duration: a.duration.min(((dur - a.start) * 100.0).round() / 100.0),
                ..*a
            })
            .collect()
    }

    /// Statistics of the samples produced so far (final once exhausted).
    pub fn stats(&self) -> SimStats {
        let a = &self.acc;
        let n = a.n.max(1) as f64;
        SimStats {
            samples: a.n,
            dropped: a.dropped,
            saturated_fraction: a.saturated as f64 / n,
            rms_free_acc: (a.s_free / n).sqrt(),
            rms_horiz_acc: (a.s_horiz / n).sqrt(),
            rms_ang_vel: (a.s_w / n).sqrt(),
            incl_range_deg: if a.n == 0 {
                [0.0, 0.0]
            } else {
                [a.incl_min, a.incl_max]
            },
        }
    }

    /// Settings, statistics, R_mis and bouts: the meta file's content.
    pub fn meta(&self) -> SimMeta {
        SimMeta {
            config: self.cfg.clone(),
            stats: self.stats(),
            r_mis: self.r_mis(),
            activities: match self.cfg.scenario {
                Scenario::Adl => Some(self.activities()),
                Scenario::Crate => None,
            },
        }
    }

    fn in_gap(&mut self, t: f64) -> bool {
        while self.gap_idx < self.gaps.len() && self.gaps[self.gap_idx].1 <= t {
            self.gap_idx += 1;
        }
        self.gap_idx < self.gaps.len() && self.gaps[self.gap_idx].0 <= t
    }

    /// Temperature at `t`, degC (`None` unless the trial simulates one).
    pub fn temperature_at(&self, t: f64) -> Option<f64> {
        let c = &self.cfg;
        c.temp.then(|| {
            c.temp_mean + c.temp_amp * (2.0 * std::f64::consts::PI * t / c.temp_period).sin()
        })
    }

    /// The offset (with its temperature drift) and the specific force `f`
    /// seen through the gain (with its drift); both as they are when the
    /// trial has no gain or temperature errors.
    fn sensor_errors(&self, t: f64, temp_c: Option<f64>, f: V3) -> (V3, V3) {
        let c = &self.cfg;
        let mut b = self.offset_at(t);
        let dt = temp_c.map_or(0.0, |v| v - c.temp_ref);
        if c.offset_per_c != [0.0; 3] {
            b += V3::from(c.offset_per_c) * dt;
        }
        if c.gain == [0.0; 3] && c.gain_per_c == [0.0; 3] {
            return (b, f);
        }
        let g = |k: usize| 1.0 + c.gain[k] + c.gain_per_c[k] * dt;
        (b, V3::new(g(0) * f[0], g(1) * f[1], g(2) * f[2]))
    }

    fn offset_at(&self, t: f64) -> V3 {
        let c = &self.cfg;
        let e = 1.0 - (-t / c.drift_tau).exp();
        V3::from(c.offset) + V3::from(c.drift) * e + self.rw
    }
}

impl Simulation {
    /// Steps the nominal clock to the next recorded sample: the offset
    /// random walk, dropouts and the movement plan advance. `None` at the
    /// end. [`Iterator::next`] and [`Simulation::skip_rows`] both go
    /// through here and [`Simulation::draw_noise`], so they draw the same
    /// random numbers in the same order.
    fn advance(&mut self) -> Option<f64> {
        loop {
            if self.k >= self.n {
                return None;
            }
            let k = self.k;
            self.k += 1;
            let t = k as f64 / self.cfg.fs;
            if k > 0 && self.rw_step > 0.0 {
                let r = &mut self.noise_rng;
                let step = V3::new(r.normal(), r.normal(), r.normal());
                self.rw += step * self.rw_step;
            }
            if self.in_gap(t) {
                self.acc.dropped += 1;
                continue;
            }
            while self.horizon <= t {
                self.body.forget_before(t);
                self.horizon = self.planner.plan(&mut self.body);
            }
            return Some(t);
        }
    }

    /// The white noise of one sample: accelerometer (when `noise` > 0) and
    /// gyroscope (when simulated with `gyro_noise` > 0), in that order.
    fn draw_noise(&mut self) -> (Option<V3>, Option<V3>) {
        let c = &self.cfg;
        let r = &mut self.noise_rng;
        let acc = (c.noise > 0.0).then(|| {
            let s = c.noise;
            V3::new(s * r.normal(), s * r.normal(), s * r.normal())
        });
        let gyr = (c.gyro && c.gyro_noise > 0.0).then(|| {
            let s = c.gyro_noise;
            V3::new(s * r.normal(), s * r.normal(), s * r.normal())
        });
        (acc, gyr)
    }

    /// Skips `rows` recorded samples without computing them (no
    /// kinematics: far faster than iterating), so that the next sample is
    /// the one the iterator would have produced after `rows` calls; returns
    /// how many were skipped (fewer at the end). A resumed simulated source
    /// continues this way. The statistics ([`Simulation::stats`]) count
    /// skipped samples but do not include their values.
    pub fn skip_rows(&mut self, rows: u64) -> u64 {
        let mut done = 0;
        while done < rows {
            if self.advance().is_none() {
                break;
            }
            self.draw_noise();
            self.acc.n += 1;
            done += 1;
        }
        done
    }
}

impl Iterator for Simulation {
    type Item = SimRow;

    fn next(&mut self) -> Option<SimRow> {
        let t = self.advance()?;
        let kin = self.body.kinematics(self.cfg.seg, &self.geo, t);
        // Segment -> sensor: v_s = R_mis R_segᵀ v_world.
        let to_sensor = |v: V3| self.r_mis * kin.seg.r.tr_mul(&v);
        let up = self.r_mis * kin.seg.r.row(2).transpose();
        let free = to_sensor(kin.acc);
        let w = to_sensor(kin.seg.w);
        let temp_c = self.temperature_at(t);
        let (b, f) = self.sensor_errors(t, temp_c, free + up * self.cfg.g0);
        let (acc_noise, gyr_noise) = self.draw_noise();
        let c = &self.cfg;
        let mut y = f + b;
        if let Some(v) = acc_noise {
            y += v;
        }
        let mut saturated = false;
        if c.sat > 0.0 {
            for v in &mut y {
                if v.abs() > c.sat {
                    *v = v.clamp(-c.sat, c.sat);
                    saturated = true;
                }
            }
        }
        let gyr = if c.gyro {
            let mut g = w + V3::from(c.gyro_bias);
            if let Some(v) = gyr_noise {
                g += v;
            }
            Some(g.into())
        } else {
            None
        };

        // Statistics.
        let a = &mut self.acc;
        a.n += 1;
        a.saturated += u64::from(saturated);
        a.s_free += free.norm_squared();
        let horiz = free - up * free.dot(&up);
        a.s_horiz += horiz.norm_squared();
        a.s_w += w.norm_squared();
        let incl = up[0].clamp(-1.0, 1.0).acos().to_degrees();
        a.incl_min = a.incl_min.min(incl);
        a.incl_max = a.incl_max.max(incl);

        Some(SimRow {
            sample: Sample {
                t,
                acc: y.into(),
                gyr,
            },
            up: up.into(),
            offset: b.into(),
            free_acc: free.into(),
            ang_vel: w.into(),
            saturated,
            temp_c,
        })
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = (self.n - self.k) as usize;
        (0, Some(left))
    }
}
