//! Crate lifting (the paper's task): a stack of crates is moved, one crate
//! at a time, between two places on either side of the subject, then back.
//!
//! One crate per `pace` seconds: a *pick* half-cycle (turn to the source
//! stack, bend to the top crate, grip, rise) and a *place* half-cycle (turn to
//! the destination, bend, release, rise). The bend depth follows the height
//! of the crate's handles (deep for the floor, shallow at hip height) and,
//! since there is less time at fast paces, the pace; timing, depth, turn
//! angle, side bend and twist vary from cycle to cycle. Turning is done with
//! small steps; the hip moves back and down as the trunk flexes.

use super::{move_angle, move_pose, osc, shift_hip, Pose};
use crate::body::{Body, HEADING, HIP, N_CH, PEL, TRK, WORLD};
use crate::math::rad;
use crate::rng::Rng;

/// Planner state of a crate-lifting trial.
#[derive(Debug, Clone)]
pub struct CratePlan {
    rng: Rng,
    pace: f64,
    /// Planned horizon.
    t: f64,
    started: bool,
    crate_h: f64,
    base: [f64; 2],
    stack: [u32; 2],
    from: usize,
    pick: bool,
    side_psi: [f64; 2],
    /// Trunk flexion for a crate on the floor at this pace (rad).
    f_floor: f64,
    upright: Pose,
    /// Share of the lowering done with the knees (0 stoop .. 1 squat).
    squat: f64,
    vigor: f64,
    /// Half the sideways distance between the two standing places, m.
    step: f64,
    /// Hip position midway between the standing places (world X, Y), m.
    home: [f64; 2],
    /// The coming place: trunk flexion (rad) and half-cycle duration (s).
    place: (f64, f64),
}

impl CratePlan {
    /// A new trial; `rng` is the plan stream.
    pub fn new(mut rng: Rng, pace: f64) -> Self {
        let n = 4 + rng.below(2) as u32;
        let crate_h = rng.range(0.24, 0.30);
        let base = [rng.range(0.0, 0.12), rng.range(0.0, 0.12)];
        // Less turning when there is little time.
        let half_turn = rng.range(25.0, 36.0) * ((pace - 0.5) / 3.0).clamp(0.45, 1.0);
        let side = rng.sign();
        let side_psi = [rad(-side * half_turn), rad(side * half_turn)];
        let depth = 1.0 - (-(pace - 1.4) / 1.05).exp();
        let f_floor = rad(88.0 * depth.max(0.2) * rng.range(0.93, 1.04));
        let upright = Pose::deg(
            [
                rng.gauss(5.0, 2.0),
                rng.gauss(0.0, 1.0),
                rng.gauss(0.0, 1.5),
            ],
            [
                rng.gauss(4.0, 2.0),
                rng.gauss(0.0, 1.5),
                rng.gauss(0.0, 2.0),
            ],
            [
                rng.gauss(3.0, 2.0),
                rng.gauss(0.0, 1.5),
                rng.gauss(0.0, 3.0),
            ],
            0.0,
        );
        CratePlan {
            squat: rng.range(0.3, 0.7),
            vigor: rng.range(0.9, 1.1),
            step: rng.range(0.015, 0.04),
            home: [0.0, 0.0],
            place: (0.0, 0.0),
            rng,
            pace,
            t: 0.0,
            started: false,
            crate_h,
            base,
            stack: [n, 0],
            from: 0,
            pick: true,
            side_psi,
            f_floor,
            upright,
        }
    }

    /// Step sideways towards stack `side` (the hip shuttles between two
    /// standing places), with a small vertical bob.
    fn step_to(&mut self, body: &mut Body, side: usize, t0: f64, t1: f64) {
        let rng = &mut self.rng;
        let mid = 0.5 * (self.side_psi[0] + self.side_psi[1]);
        let sign = if self.side_psi[side] > mid { 1.0 } else { -1.0 };
        let half = self.vigor * self.step * rng.range(0.8, 1.2);
        let (s, c) = mid.sin_cos();
        // Lateral of the mid heading: (-sin, cos).
        let x = self.home[0] - s * sign * half;
        let y = self.home[1] + c * sign * half;
        body.ch[WORLD].move_to(t0, t1, x);
        body.ch[WORLD + 1].move_to(t0, t1, y);
        osc(
            body,
            HIP + 2,
            t0,
            t1,
            0.5 * (t1 - t0),
            0.003,
            1.0 / (t1 - t0),
            0.0,
        );
    }

    /// Trunk flexion (rad) to reach handles at height `grip` (m).
    fn flexion_for(&mut self, grip: f64) -> f64 {
        let frac = ((1.1 - grip) / 0.8).clamp(0.0, 1.0);
        let lean = self.upright.trk[0];
        let f = lean + (self.f_floor - lean) * frac + rad(self.rng.gauss(0.0, 4.0));
        f.clamp(lean + rad(8.0), rad(96.0))
    }

    /// Channel values at t = 0: standing upright facing the source stack.
    pub fn initial(&self) -> [f64; N_CH] {
        let mut c = self.upright.channels();
        c[HEADING] = 0.5 * (self.side_psi[0] + self.side_psi[1]);
        c
    }

    /// Plan the next half-cycle; returns the new horizon.
    ///
    /// A half-cycle runs from the start of one bend to the start of the
    /// next: bend, hold (grip or release), rise, and, overlapping the end of
    /// the rise, the turn towards the next stack.
    pub fn plan(&mut self, body: &mut Body) -> f64 {
        if !self.started {
            // Quiet standing, then turn to the first stack.
            self.started = true;
            let t_turn = self.rng.range(1.0, 2.0);
            let tt = self.rng.range(0.5, 0.8);
            move_angle(body, HEADING, t_turn, t_turn + tt, self.side_psi[self.from]);
            self.step_to(body, self.from, t_turn, t_turn + tt);
            self.t = t_turn + 0.8 * tt;
            return self.t;
        }
        let t0 = self.t;
        let to = 1 - self.from;
        // Trunk flexion of this bend and the duration of this half-cycle.
        let (f, h) = if self.pick {
            // Plan the whole crate: the pick and the place share one period,
            // the deeper bend taking longer.
            let grip_pick =
                self.base[self.from] + f64::from(self.stack[self.from]) * self.crate_h - 0.05;
            let grip_place = self.base[to] + f64::from(self.stack[to] + 1) * self.crate_h - 0.05;
            let f_pick = self.flexion_for(grip_pick);
            let f_place = self.flexion_for(grip_place);
            let period = self.pace * self.rng.gauss_clip(1.0, 0.06, 0.85, 1.15);
            let lean = self.upright.trk[0];
            let w = |f: f64| 0.6 + ((f - lean) / (self.f_floor - lean)).max(0.0).sqrt();
            let (wp, wq) = (w(f_pick), w(f_place));
            let h_pick = period * wp / (wp + wq);
            self.place = (f_place, period - h_pick);
            self.stack[self.from] -= 1;
            (f_pick, h_pick)
        } else {
            self.stack[to] += 1;
            if self.stack[self.from] == 0 {
                self.from = to;
            }
            self.place
        };
        let rng = &mut self.rng;
        let lean = self.upright.trk[0];
        let bend = f - lean;
        let pel = self.upright.pel[0] + bend * (0.45 + 0.1 * (1.0 - bend / rad(90.0)).max(0.0));
        let gamma =
            (self.upright.thi[0] + 1.3 * self.squat * bend * rng.range(0.8, 1.2)).min(rad(110.0));
        let hip_z = -0.5 * (1.0 - gamma.cos()) - 0.02 * bend / rad(90.0);
        let back = -0.08 * bend.sin() * (1.0 - 0.5 * self.squat);
        let lat = rad(rng.gauss(0.0, 4.0));
        let twist = rad(rng.gauss(0.0, 7.0));
        let bottom = Pose {
            pel: [
                pel,
                self.upright.pel[1] + 0.4 * lat,
                self.upright.pel[2] + 0.4 * twist,
            ],
            trk: [f, self.upright.trk[1] + lat, self.upright.trk[2] + twist],
            thi: [
                gamma,
                self.upright.thi[1],
                self.upright.thi[2] + 0.3 * twist,
            ],
            z: hip_z,
        };
        let mut up = self.upright;
        if self.pick {
            // Carrying: the load in front pulls the trunk slightly back.
            up.trk[0] -= rad(rng.range(0.0, 3.0));
        }

        // Timing: bend, hold, rise fill the half-cycle; the turn to the
        // next stack is centred on the end of the rise.
        let th = 0.08 * h * rng.range(0.6, 1.4);
        let rest = (0.94 * h - th).max(0.3);
        let share = rng.range(0.45, 0.55);
        let td = rest * share;
        let tu = rest * (1.0 - share);
        let tt = (0.4 * h).clamp(0.35, 0.75) * rng.range(0.9, 1.1);

        move_pose(body, t0, t0 + td, &bottom);
        shift_hip(body, t0, t0 + td, back, 0.0);
        // Never quite still at the bottom: reaching, gripping, letting go.
        let creep = rad(rng.range(-1.0, 3.0)) * (th / 0.4).powi(2).min(1.0);
        body.ch[TRK].move_to(t0 + td, t0 + td + th, f + creep);
        body.ch[PEL].move_to(t0 + td, t0 + td + th, pel + 0.4 * creep);
        let t2 = t0 + td + th;
        move_pose(body, t2, t2 + tu, &up);
        shift_hip(body, t2, t2 + tu, -back, 0.0);

        // Turn towards where the next bend happens, stepping sideways.
        let next_side = if self.pick { to } else { self.from };
        let psi = self.side_psi[next_side] + rad(rng.gauss(0.0, 3.0));
        let tr = t2 + tu - 0.5 * tt;
        move_angle(body, HEADING, tr, tr + tt, psi);
        self.step_to(body, next_side, tr, tr + tt);

        self.pick = !self.pick;
        self.t = t0 + h;
        self.t
    }
}
