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

use super::{move_angle, move_pose, shift_hip, steps, Pose};
use crate::body::{Body, HEADING, N_CH};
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
}

impl CratePlan {
    /// A new trial; `rng` is the plan stream.
    pub fn new(mut rng: Rng, pace: f64) -> Self {
        let n = 4 + rng.below(2) as u32;
        let crate_h = rng.range(0.24, 0.30);
        let base = [rng.range(0.0, 0.12), rng.range(0.0, 0.12)];
        let half_turn = rng.range(27.0, 38.0);
        let side = rng.sign();
        let side_psi = [rad(-side * half_turn), rad(side * half_turn)];
        let depth = 1.0 - (-(pace - 1.0) / 1.25).exp();
        let f_floor = rad(90.0 * depth * rng.range(0.92, 1.04));
        let upright = Pose::deg(
            [rng.gauss(5.0, 2.0), rng.gauss(0.0, 1.0), rng.gauss(0.0, 1.5)],
            [rng.gauss(5.0, 2.0), rng.gauss(0.0, 1.5), rng.gauss(0.0, 2.0)],
            [rng.gauss(3.0, 2.0), rng.gauss(0.0, 1.5), rng.gauss(0.0, 3.0)],
            0.0,
        );
        CratePlan {
            squat: rng.range(0.25, 0.55),
            vigor: rng.range(0.9, 1.1),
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

    /// Channel values at t = 0: standing upright facing the source stack.
    pub fn initial(&self) -> [f64; N_CH] {
        let mut c = self.upright.channels();
        c[HEADING] = 0.5 * (self.side_psi[0] + self.side_psi[1]);
        c
    }

    /// Plan the next half-cycle; returns the new horizon.
    pub fn plan(&mut self, body: &mut Body) -> f64 {
        if !self.started {
            self.started = true;
            self.t = self.rng.range(1.0, 2.0);
            return self.t;
        }
        let rng = &mut self.rng;
        let t0 = self.t;
        let h = 0.5 * self.pace * rng.gauss_clip(1.0, 0.06, 0.85, 1.15);
        let to = 1 - self.from;
        let side = if self.pick { self.from } else { to };

        // Handle height of the crate to pick / of the crate once placed.
        let grip = if self.pick {
            self.base[self.from] + f64::from(self.stack[self.from]) * self.crate_h - 0.05
        } else {
            self.base[to] + f64::from(self.stack[to] + 1) * self.crate_h - 0.05
        };
        if self.pick {
            self.stack[self.from] -= 1;
        } else {
            self.stack[to] += 1;
            if self.stack[self.from] == 0 {
                self.from = to;
            }
        }
        let frac = ((1.15 - grip) / 1.0).clamp(0.0, 1.0);
        let lean = self.upright.trk[0];
        let f = (lean + (self.f_floor - lean) * frac + rad(rng.gauss(0.0, 4.0))).max(lean + rad(8.0));
        let bend = f - lean;
        let pel = self.upright.pel[0] + bend * (0.42 + 0.1 * (1.0 - bend / rad(90.0)).max(0.0));
        let gamma = (self.upright.thi[0] + self.squat * bend * rng.range(0.8, 1.2)).min(rad(100.0));
        let hip_z = -0.45 * (1.0 - gamma.cos()) - 0.01;
        let back = -0.12 * bend.sin() * (1.0 - 0.5 * self.squat);
        let lat = rad(rng.gauss(0.0, 4.0));
        let twist = rad(rng.gauss(0.0, 7.0));
        let bottom = Pose {
            pel: [pel, self.upright.pel[1] + 0.4 * lat, self.upright.pel[2] + 0.4 * twist],
            trk: [f, self.upright.trk[1] + lat, self.upright.trk[2] + twist],
            thi: [gamma, self.upright.thi[1], self.upright.thi[2] + 0.3 * twist],
            z: hip_z,
        };
        let mut up = self.upright;
        if self.pick {
            // Carrying: the load in front pulls the trunk slightly back.
            up.trk[0] -= rad(rng.range(0.0, 3.0));
        }

        // Timing.
        let j = |rng: &mut Rng| rng.range(0.9, 1.1);
        let mut tt = (0.34 * h).clamp(0.3, 0.85) * j(rng);
        let mut td = (0.26 * h).clamp(0.22, 1.0) * j(rng);
        let mut th = (0.12 * h).clamp(0.08, 0.5) * rng.range(0.8, 1.2);
        let mut tu = (0.28 * h).clamp(0.25, 1.05) * j(rng);
        let total = 0.7 * tt + td + th + tu;
        if total > 0.97 * h {
            let k = 0.97 * h / total;
            tt *= k;
            td *= k;
            th *= k;
            tu *= k;
        }

        // Turn with small steps.
        let psi = self.side_psi[side] + rad(rng.gauss(0.0, 3.0));
        move_angle(body, HEADING, t0, t0 + tt, psi);
        let step_amp = self.vigor * rng.range(0.015, 0.03);
        steps(body, rng, t0, t0 + tt, step_amp);

        // Bend, hold, rise.
        let t1 = t0 + 0.7 * tt;
        move_pose(body, t1, t1 + td, &bottom);
        shift_hip(body, t1, t1 + td, back, 0.0);
        let t2 = t1 + td + th;
        move_pose(body, t2, t2 + tu, &up);
        shift_hip(body, t2, t2 + tu, -back, 0.0);

        self.pick = !self.pick;
        self.t = t0 + h;
        self.t
    }
}
