//! Movement planners: they append smooth moves to the body's channels a
//! chunk (one crate half-cycle, one daily-life bout) at a time, so a
//! simulation of any length streams with bounded memory.

use serde::{Deserialize, Serialize};

use crate::body::{Body, HEADING, HIP, N_CH, PEL, SPEED, THI, TRK, WORLD};
use crate::math::{nearest_angle, rad};
use crate::rng::Rng;
use crate::track::Osc;

pub mod adl;
pub mod crate_lift;

/// A daily-life activity (posture or movement), as named in the meta file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Posture {
    /// Standing still.
    Stand,
    /// Standing with activity: weight shifts, steps, turns, bending, reaching.
    StandActive,
    /// Walking, with turns.
    Walk,
    /// Sitting.
    Sit,
    /// Lying on the back.
    LieBack,
    /// Lying on the left side.
    LieLeft,
    /// Lying on the right side.
    LieRight,
    /// Lying face down.
    Prone,
}

impl Posture {
    /// Name as in the meta file.
    pub fn name(self) -> &'static str {
        match self {
            Posture::Stand => "stand",
            Posture::StandActive => "stand_active",
            Posture::Walk => "walk",
            Posture::Sit => "sit",
            Posture::LieBack => "lie_back",
            Posture::LieLeft => "lie_left",
            Posture::LieRight => "lie_right",
            Posture::Prone => "prone",
        }
    }

    /// Standing or walking.
    pub fn is_upright(self) -> bool {
        matches!(self, Posture::Stand | Posture::StandActive | Posture::Walk)
    }

    /// One of the lying postures.
    pub fn is_lying(self) -> bool {
        matches!(
            self,
            Posture::LieBack | Posture::LieLeft | Posture::LieRight | Posture::Prone
        )
    }
}

/// One bout of daily life: `[start, name, duration]` in the meta file. The
/// transition into the bout precedes `start`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(from = "(f64, Posture, f64)", into = "(f64, Posture, f64)")]
pub struct Activity {
    /// When the posture is reached, s.
    pub start: f64,
    /// What.
    pub posture: Posture,
    /// How long it is held, s.
    pub duration: f64,
}

impl From<(f64, Posture, f64)> for Activity {
    fn from((start, posture, duration): (f64, Posture, f64)) -> Self {
        Activity {
            start,
            posture,
            duration,
        }
    }
}

impl From<Activity> for (f64, Posture, f64) {
    fn from(a: Activity) -> Self {
        (a.start, a.posture, a.duration)
    }
}

/// Target angles of the three segments (rad) and the hip level (m).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose {
    /// Pelvis flexion, lateral bend, twist.
    pub pel: [f64; 3],
    /// Trunk flexion, lateral bend, twist.
    pub trk: [f64; 3],
    /// Thigh hip-flexion, abduction, rotation.
    pub thi: [f64; 3],
    /// Hip centre height relative to standing, m.
    pub z: f64,
}

impl Pose {
    /// Channel values of this pose, heading and horizontal position zero.
    pub fn channels(&self) -> [f64; N_CH] {
        let mut c = [0.0; N_CH];
        c[PEL..PEL + 3].copy_from_slice(&self.pel);
        c[TRK..TRK + 3].copy_from_slice(&self.trk);
        c[THI..THI + 3].copy_from_slice(&self.thi);
        c[HIP + 2] = self.z;
        c
    }

    /// A pose in degrees (hip level in m).
    pub fn deg(pel: [f64; 3], trk: [f64; 3], thi: [f64; 3], z: f64) -> Self {
        Pose {
            pel: pel.map(rad),
            trk: trk.map(rad),
            thi: thi.map(rad),
            z,
        }
    }
}

/// Move one angle channel to (the nearest equivalent of) `target`.
pub fn move_angle(body: &mut Body, ch: usize, t0: f64, t1: f64, target: f64) {
    let cur = body.ch[ch].last_x();
    body.ch[ch].move_to(t0, t1, nearest_angle(cur, target));
}

/// Move all segment angles and the hip level to `pose` between t0 and t1.
pub fn move_pose(body: &mut Body, t0: f64, t1: f64, pose: &Pose) {
    for i in 0..3 {
        move_angle(body, PEL + i, t0, t1, pose.pel[i]);
        move_angle(body, TRK + i, t0, t1, pose.trk[i]);
        move_angle(body, THI + i, t0, t1, pose.thi[i]);
    }
    body.ch[HIP + 2].move_to(t0, t1, pose.z);
}

/// Shift the hip horizontally by (`fwd`, `left`) in the heading frame as
/// planned at the end of the heading channel, between t0 and t1.
pub fn shift_hip(body: &mut Body, t0: f64, t1: f64, fwd: f64, left: f64) {
    let psi = body.ch[HEADING].last_x();
    let (s, c) = psi.sin_cos();
    let x = body.ch[WORLD].last_x() + c * fwd - s * left;
    let y = body.ch[WORLD + 1].last_x() + s * fwd + c * left;
    body.ch[WORLD].move_to(t0, t1, x);
    body.ch[WORLD + 1].move_to(t0, t1, y);
}

/// Add an oscillator to channel `ch`.
#[allow(clippy::too_many_arguments)]
pub fn osc(
    body: &mut Body,
    ch: usize,
    t_on: f64,
    t_off: f64,
    ramp: f64,
    amp: f64,
    freq: f64,
    phase: f64,
) {
    body.ch[ch].add_osc(Osc {
        t_on,
        t_off,
        ramp,
        amp,
        freq,
        phase,
    });
}

/// Stepping in place while turning or shuffling: a lateral sway at the
/// stride frequency and a vertical bounce at the step frequency.
pub fn steps(body: &mut Body, rng: &mut Rng, t0: f64, t1: f64, amp: f64) {
    let d = t1 - t0;
    if d < 0.2 || amp <= 0.0 {
        return;
    }
    let n = (d * 2.0).round().max(1.0); // steps, ~2 per second
    let f_stride = n / (2.0 * d);
    let ph = if rng.chance(0.5) {
        0.0
    } else {
        std::f64::consts::PI
    };
    osc(body, HIP + 1, t0, t1, 0.3 * d, amp, f_stride, ph);
    osc(
        body,
        HIP + 2,
        t0,
        t1,
        0.3 * d,
        0.15 * amp,
        2.0 * f_stride,
        -std::f64::consts::FRAC_PI_2,
    );
    osc(
        body,
        PEL + 1,
        t0,
        t1,
        0.3 * d,
        0.6 * amp,
        f_stride,
        ph + 0.3,
    );
}

/// What the sway layer should look like.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Still {
    /// Standing: sway of the whole body over the feet.
    Upright,
    /// Sitting: trunk sway, breathing.
    Seated,
    /// Lying: breathing, rare fidgets.
    Lying,
}

/// Postural sway, breathing and small posture adjustments around `pose`
/// during a still bout [t0, t1], scaled by `k` (0 = none at all).
pub fn sway(body: &mut Body, rng: &mut Rng, t0: f64, t1: f64, pose: &Pose, kind: Still, k: f64) {
    if k <= 0.0 || t1 - t0 < 1.0 {
        return;
    }
    let (hip_amp, ang_amp, adj_deg, adj_every) = match kind {
        Still::Upright => (0.0025, 0.25, 0.6, 12.0),
        Still::Seated => (0.0015, 0.35, 1.0, 20.0),
        Still::Lying => (0.0012, 0.15, 0.8, 40.0),
    };
    let ramp = 1.5f64.min(0.3 * (t1 - t0));
    for ch in [HIP, HIP + 1] {
        for _ in 0..2 {
            let f = rng.range(0.1, 0.7);
            let a = k * hip_amp * rng.range(0.5, 1.5);
            osc(body, ch, t0, t1, ramp, a, f, rng.range(0.0, 6.3));
        }
    }
    for ch in [PEL, TRK, TRK + 1, THI] {
        let f = rng.range(0.1, 0.5);
        let a = k * rad(ang_amp) * rng.range(0.5, 1.5);
        osc(body, ch, t0, t1, ramp, a, f, rng.range(0.0, 6.3));
    }
    // Breathing.
    let fb = rng.range(0.2, 0.33);
    let ph = rng.range(0.0, 6.3);
    osc(body, TRK, t0, t1, ramp, k * rad(0.2), fb, ph);
    osc(body, HIP + 2, t0, t1, ramp, k * 0.001, fb, ph);
    // Small posture adjustments (not accumulating).
    let mut t = t0 + rng.range(0.3, 1.0) * adj_every;
    while t < t1 - 4.0 {
        let d = rng.range(1.5, 4.0);
        for (ch, base) in [
            (PEL, pose.pel[0]),
            (TRK, pose.trk[0]),
            (TRK + 1, pose.trk[1]),
            (TRK + 2, pose.trk[2]),
            (THI, pose.thi[0]),
        ] {
            let cur = body.ch[ch].last_x();
            let target = nearest_angle(cur, base) + k * rad(adj_deg) * rng.normal();
            body.ch[ch].move_to(t, t + d, target);
        }
        t += d + rng.range(0.5, 1.5) * adj_every;
    }
}

/// The planner of a scenario.
#[derive(Debug, Clone)]
pub enum Planner {
    /// Crate lifting.
    Crate(crate_lift::CratePlan),
    /// Daily life.
    Adl(adl::AdlPlan),
}

impl Planner {
    /// Channel values at t = 0.
    pub fn initial(&self) -> [f64; N_CH] {
        match self {
            Planner::Crate(p) => p.initial(),
            Planner::Adl(p) => p.initial(),
        }
    }

    /// Plan the next chunk from the current horizon; returns the new horizon.
    pub fn plan(&mut self, body: &mut Body) -> f64 {
        let end = match self {
            Planner::Crate(p) => p.plan(body),
            Planner::Adl(p) => p.plan(body),
        };
        // Every channel is planned at least to the horizon (some beyond):
        // a channel rests exactly after its last knot until its next move.
        body.hold_all(end);
        debug_assert!(body.ch[SPEED].last_x().abs() < 1e-12);
        end
    }

    /// Daily-life bouts planned so far (empty for crate lifting).
    pub fn activities(&self) -> &[Activity] {
        match self {
            Planner::Crate(_) => &[],
            Planner::Adl(p) => p.activities(),
        }
    }
}
