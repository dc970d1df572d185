//! Daily life: a Markov chain of bouts (stand, stand_active, walk, sit,
//! lie_back, lie_left, lie_right, prone) with realistic durations and
//! transitions (sit-to-stand with the forward lean, lying down, rolling over).
//!
//! Long recordings follow the clock: from 23:00 to 07:00 the subject goes to
//! bed and sleeps in long lying bouts with posture changes (and the odd trip
//! out of bed); days restart with getting up. Bouts are planned one at a time.

use std::collections::VecDeque;
use std::f64::consts::{FRAC_PI_2, PI};

use super::{move_angle, move_pose, osc, shift_hip, steps, sway, Activity, Pose, Posture, Still};
use crate::body::{Body, HEADING, HIP, N_CH, PEL, SPEED, THI, TRK};
use crate::math::rad;
use crate::rng::Rng;

/// Planner state of a daily-life recording.
#[derive(Debug, Clone)]
pub struct AdlPlan {
    rng: Rng,
    sway: f64,
    start_hour: f64,
    /// Planned horizon.
    t: f64,
    state: Posture,
    pose: Pose,
    /// The subject's own standing pose.
    stand: Pose,
    forced: VecDeque<Posture>,
    activities: Vec<Activity>,
    started: bool,
}

fn r2(x: f64) -> f64 {
    (x * 100.0).round() / 100.0
}

impl AdlPlan {
    /// A new recording; `rng` is the plan stream.
    pub fn new(mut rng: Rng, sway: f64, start_hour: f64) -> Self {
        let stand = Pose::deg(
            [
                rng.gauss(4.0, 2.0),
                rng.gauss(0.0, 1.0),
                rng.gauss(0.0, 2.0),
            ],
            [
                rng.gauss(4.0, 2.5),
                rng.gauss(0.0, 1.5),
                rng.gauss(0.0, 2.0),
            ],
            [
                rng.gauss(3.0, 2.0),
                rng.gauss(0.0, 1.5),
                rng.gauss(0.0, 4.0),
            ],
            0.0,
        );
        AdlPlan {
            rng,
            sway,
            start_hour,
            t: 0.0,
            state: Posture::Stand,
            pose: stand,
            stand,
            forced: VecDeque::new(),
            activities: Vec::new(),
            started: false,
        }
    }

    /// Channel values at t = 0: standing.
    pub fn initial(&self) -> [f64; N_CH] {
        self.stand.channels()
    }

    /// Bouts planned so far.
    pub fn activities(&self) -> &[Activity] {
        &self.activities
    }

    fn is_night(&self, t: f64) -> bool {
        let h = (self.start_hour + t / 3600.0).rem_euclid(24.0);
        !(7.0..23.0).contains(&h)
    }

    /// Plan the next transition and bout; returns the new horizon.
    pub fn plan(&mut self, body: &mut Body) -> f64 {
        if !self.started {
            self.started = true;
            let d = self.duration(Posture::Stand, false);
            self.bout(body, Posture::Stand, 0.0, d);
            self.activities.push(Activity {
                start: 0.0,
                posture: Posture::Stand,
                duration: r2(d),
            });
            self.t = d;
            return d;
        }
        let night = self.is_night(self.t);
        let next = self.next_posture(night);
        let from = self.state;
        let target = self.pose_of(next);
        let t_start = self.transition(body, from, next, &target, self.t);
        let start = r2(t_start);
        let d = r2(self.duration(next, night && next.is_lying()));
        self.state = next;
        self.pose = target;
        self.bout(body, next, start, d);
        self.activities.push(Activity {
            start,
            posture: next,
            duration: d,
        });
        self.t = start + d;
        self.t
    }

    fn next_posture(&mut self, night: bool) -> Posture {
        use Posture::*;
        if let Some(p) = self.forced.pop_front() {
            return p;
        }
        let s = self.state;
        if night {
            if s.is_lying() {
                if self.rng.chance(0.05) {
                    // A trip out of bed.
                    self.forced.extend([Stand, Walk, Stand, Sit, LieBack]);
                    return Sit;
                }
                let w = match s {
                    LieBack => [0.0, 0.45, 0.45, 0.1],
                    LieLeft => [0.55, 0.0, 0.35, 0.1],
                    LieRight => [0.55, 0.35, 0.0, 0.1],
                    _ => [0.4, 0.3, 0.3, 0.0],
                };
                return [LieBack, LieLeft, LieRight, Prone][self.rng.weighted(&w)];
            }
            // Going to bed.
            return match s {
                Sit => {
                    let w = [0.6, 0.2, 0.2];
                    [LieBack, LieLeft, LieRight][self.rng.weighted(&w)]
                }
                Walk | StandActive | Stand => Sit,
                _ => Sit,
            };
        }
        if s.is_lying() && self.was_night_before() {
            // Getting up in the morning.
            self.forced.extend([Stand, Walk]);
            return Sit;
        }
        let (opts, w): (&[Posture], &[f64]) = match s {
            Stand => (&[Walk, StandActive, Sit], &[0.35, 0.25, 0.4]),
            StandActive => (&[Stand, Walk, Sit], &[0.45, 0.4, 0.15]),
            Walk => (&[Stand, StandActive, Sit], &[0.45, 0.3, 0.25]),
            Sit => (
                &[Stand, LieBack, LieLeft, LieRight],
                &[0.65, 0.2, 0.075, 0.075],
            ),
            LieBack => (&[LieLeft, LieRight, Prone, Sit], &[0.3, 0.3, 0.05, 0.35]),
            LieLeft => (&[LieBack, LieRight, Prone, Sit], &[0.45, 0.15, 0.05, 0.35]),
            LieRight => (&[LieBack, LieLeft, Prone, Sit], &[0.45, 0.15, 0.05, 0.35]),
            Prone => (&[LieBack, LieLeft, LieRight], &[0.4, 0.3, 0.3]),
        };
        opts[self.rng.weighted(w)]
    }

    fn was_night_before(&self) -> bool {
        self.t > 60.0 && self.is_night(self.t - 60.0 * 30.0)
    }

    fn duration(&mut self, p: Posture, night: bool) -> f64 {
        let r = &mut self.rng;
        if night {
            return match p {
                Posture::Prone => r.lognormal_clip(600.0, 0.6, 120.0, 2400.0),
                _ => r.lognormal_clip(1100.0, 0.6, 180.0, 3600.0),
            };
        }
        match p {
            Posture::Stand => r.lognormal_clip(20.0, 0.8, 5.0, 120.0),
            Posture::StandActive => r.lognormal_clip(40.0, 0.7, 5.0, 300.0),
            Posture::Walk => r.lognormal_clip(20.0, 0.9, 5.0, 600.0),
            Posture::Sit => r.lognormal_clip(120.0, 0.9, 20.0, 360.0),
            Posture::Prone => r.lognormal_clip(120.0, 0.7, 30.0, 360.0),
            _ => r.lognormal_clip(200.0, 0.7, 30.0, 360.0),
        }
    }

    fn pose_of(&mut self, p: Posture) -> Pose {
        let r = &mut self.rng;
        let st = self.stand;
        let j = |r: &mut Rng, sd: f64| rad(r.gauss(0.0, sd));
        match p {
            Posture::Stand | Posture::StandActive => Pose {
                pel: [
                    st.pel[0] + j(r, 1.0),
                    st.pel[1] + j(r, 0.7),
                    st.pel[2] + j(r, 1.0),
                ],
                trk: [
                    st.trk[0] + j(r, 1.5),
                    st.trk[1] + j(r, 1.0),
                    st.trk[2] + j(r, 1.5),
                ],
                thi: [
                    st.thi[0] + j(r, 1.0),
                    st.thi[1] + j(r, 1.0),
                    st.thi[2] + j(r, 2.0),
                ],
                z: 0.0,
            },
            Posture::Walk => Pose {
                pel: [st.pel[0] + rad(2.0), st.pel[1], st.pel[2]],
                trk: [st.trk[0] + rad(r.range(1.0, 4.0)), st.trk[1], st.trk[2]],
                thi: [st.thi[0] + rad(8.0), st.thi[1], st.thi[2]],
                z: 0.0,
            },
            Posture::Sit => Pose::deg(
                [-r.range(15.0, 38.0), r.gauss(0.0, 2.0), r.gauss(0.0, 3.0)],
                [r.range(0.0, 22.0), r.gauss(0.0, 3.0), r.gauss(0.0, 5.0)],
                [r.range(80.0, 100.0), r.gauss(0.0, 4.0), r.gauss(0.0, 8.0)],
                -0.45,
            ),
            Posture::LieBack => {
                let knees_up = r.chance(0.2);
                Pose::deg(
                    [-r.range(86.0, 94.0), r.gauss(0.0, 3.0), r.gauss(0.0, 5.0)],
                    [-r.range(62.0, 88.0), r.gauss(0.0, 3.0), r.gauss(0.0, 5.0)],
                    [
                        if knees_up {
                            r.range(115.0, 140.0)
                        } else {
                            r.range(85.0, 95.0)
                        },
                        r.gauss(0.0, 4.0),
                        r.gauss(0.0, 8.0),
                    ],
                    -0.35,
                )
            }
            Posture::LieLeft | Posture::LieRight => {
                let s = if p == Posture::LieLeft { 1.0 } else { -1.0 };
                Pose::deg(
                    [
                        -r.range(84.0, 96.0),
                        r.gauss(0.0, 4.0),
                        s * r.range(75.0, 100.0),
                    ],
                    [
                        -r.range(70.0, 95.0),
                        r.gauss(0.0, 5.0),
                        s * r.range(70.0, 100.0),
                    ],
                    [
                        r.range(60.0, 110.0),
                        r.gauss(0.0, 6.0),
                        s * r.range(70.0, 100.0),
                    ],
                    -0.32,
                )
            }
            Posture::Prone => Pose::deg(
                [
                    -r.range(86.0, 94.0),
                    r.gauss(0.0, 3.0),
                    180.0 + r.gauss(0.0, 5.0),
                ],
                [
                    -r.range(80.0, 95.0),
                    r.gauss(0.0, 3.0),
                    180.0 + r.gauss(0.0, 8.0),
                ],
                [
                    r.range(85.0, 95.0),
                    r.gauss(0.0, 4.0),
                    180.0 + r.gauss(0.0, 8.0),
                ],
                -0.38,
            ),
        }
    }

    /// Plan the transition from `from` to `to` starting at t0; returns when
    /// the new posture is reached.
    fn transition(
        &mut self,
        body: &mut Body,
        from: Posture,
        to: Posture,
        pose: &Pose,
        t0: f64,
    ) -> f64 {
        let r = &mut self.rng;
        if from.is_upright() && to.is_upright() {
            let d = r.range(1.5, 2.6);
            move_pose(body, t0, t0 + 0.8 * d, pose);
            let psi = body.ch[HEADING].last_x() + rad(r.gauss(0.0, 15.0));
            move_angle(body, HEADING, t0, t0 + 0.8 * d, psi);
            return t0 + d;
        }
        if from.is_upright() && to == Posture::Sit {
            // Turn round to the chair, then sit down: lean forward, hips back and down.
            let d = r.range(2.2, 3.4);
            let turn = rad(r.range(-180.0, 180.0)) * r.range(0.0, 1.0);
            let t_turn = 0.4 * d;
            let psi = body.ch[HEADING].last_x() + turn;
            move_angle(body, HEADING, t0, t0 + t_turn, psi);
            steps(body, r, t0, t0 + t_turn, 0.02 * (turn.abs() / PI).sqrt());
            let t1 = t0 + 0.35 * d;
            let tm = t0 + 0.68 * d;
            let mid = Pose {
                pel: [rad(r.range(5.0, 15.0)), pose.pel[1], pose.pel[2]],
                trk: [
                    pose.trk[0] + rad(r.range(20.0, 35.0)),
                    pose.trk[1],
                    pose.trk[2],
                ],
                thi: [rad(r.range(45.0, 60.0)), pose.thi[1], pose.thi[2]],
                z: -0.22,
            };
            move_pose(body, t1, tm, &mid);
            move_pose(body, tm, t0 + d, pose);
            shift_hip(body, t1, t0 + d, -0.15, 0.0);
            return t0 + d;
        }
        if from == Posture::Sit && to.is_upright() {
            // Lean forward, lift off, extend.
            let d = r.range(1.8, 3.0);
            let tm = t0 + 0.42 * d;
            let mid = Pose {
                pel: [rad(r.range(10.0, 20.0)), pose.pel[1], pose.pel[2]],
                trk: [rad(r.range(35.0, 48.0)), pose.trk[1], pose.trk[2]],
                thi: [rad(r.range(65.0, 80.0)), pose.thi[1], pose.thi[2]],
                z: -0.38,
            };
            move_pose(body, t0, tm, &mid);
            move_pose(body, tm, t0 + d, pose);
            shift_hip(body, t0, t0 + d, 0.15, 0.0);
            return t0 + d;
        }
        if from == Posture::Sit && to.is_lying() {
            // Swing the legs onto the bed while reclining.
            let d = r.range(2.5, 4.0);
            let psi = body.ch[HEADING].last_x() + r.sign() * FRAC_PI_2;
            move_angle(body, HEADING, t0 + 0.1 * d, t0 + 0.7 * d, psi);
            let tm = t0 + 0.5 * d;
            let mid = Pose {
                pel: [rad(-50.0), pose.pel[1], 0.4 * pose.pel[2]],
                trk: [rad(-30.0), pose.trk[1], 0.4 * pose.trk[2]],
                thi: [rad(90.0), pose.thi[1], 0.4 * pose.thi[2]],
                z: -0.38,
            };
            move_pose(body, t0, tm, &mid);
            move_pose(body, tm, t0 + d, pose);
            shift_hip(body, t0, t0 + d, -0.1, 0.0);
            return t0 + d;
        }
        if from.is_lying() && to == Posture::Sit {
            // Roll back if needed, sit up, swing the legs off the bed.
            let d = r.range(2.8, 4.5);
            let tm = t0 + 0.5 * d;
            let mid = Pose {
                pel: [rad(-45.0), body.ch[PEL + 1].last_x(), 0.0],
                trk: [rad(-20.0), body.ch[TRK + 1].last_x(), 0.0],
                thi: [rad(90.0), body.ch[THI + 1].last_x(), 0.0],
                z: -0.38,
            };
            move_pose(body, t0, tm, &mid);
            move_pose(body, tm, t0 + d, pose);
            let psi = body.ch[HEADING].last_x() + r.sign() * FRAC_PI_2;
            move_angle(body, HEADING, t0 + 0.3 * d, t0 + 0.9 * d, psi);
            shift_hip(body, t0, t0 + d, 0.1, 0.0);
            return t0 + d;
        }
        if from.is_lying() && to.is_lying() {
            // Roll over: hips lifted a little, trunk leads, thigh follows.
            let d = r.range(1.6, 3.0);
            let lift = r.range(0.03, 0.08);
            body.ch[HIP + 2].move_to(t0, t0 + 0.5 * d, pose.z + lift);
            body.ch[HIP + 2].move_to(t0 + 0.5 * d, t0 + d, pose.z);
            let roll = |ch: usize, tgt: f64, a: f64, b: f64, body: &mut Body| {
                let cur = body.ch[ch].last_x();
                let mut t = crate::math::nearest_angle(cur, tgt);
                // Roll over through lying on the back, not the belly,
                // when the two ways are about as long.
                if (t - cur).abs() > rad(170.0) {
                    let supine = (cur / std::f64::consts::TAU).round() * std::f64::consts::TAU;
                    let alt = if t > cur {
                        t - std::f64::consts::TAU
                    } else {
                        t + std::f64::consts::TAU
                    };
                    let passes = |x: f64| (cur.min(x)..=cur.max(x)).contains(&supine);
                    if !passes(t) && passes(alt) {
                        t = alt;
                    }
                }
                body.ch[ch].move_to(t0 + a * d, t0 + b * d, t);
            };
            roll(TRK + 2, pose.trk[2], 0.0, 0.85, body);
            roll(PEL + 2, pose.pel[2], 0.1, 1.0, body);
            roll(THI + 2, pose.thi[2], 0.2, 1.0, body);
            for i in 0..2 {
                move_angle(body, PEL + i, t0, t0 + d, pose.pel[i]);
                move_angle(body, TRK + i, t0, t0 + 0.9 * d, pose.trk[i]);
                move_angle(body, THI + i, t0 + 0.1 * d, t0 + d, pose.thi[i]);
            }
            shift_hip(body, t0, t0 + d, 0.0, r.gauss(0.0, 0.08));
            return t0 + d;
        }
        // Anything else (not produced by the chain): go there directly.
        let d = r.range(2.0, 3.0);
        move_pose(body, t0, t0 + d, pose);
        t0 + d
    }

    /// Plan the content of a bout [t0, t0 + d].
    fn bout(&mut self, body: &mut Body, p: Posture, t0: f64, d: f64) {
        let t1 = t0 + d;
        let pose = self.pose;
        match p {
            Posture::Stand => sway(
                body,
                &mut self.rng,
                t0,
                t1,
                &pose,
                Still::Upright,
                self.sway,
            ),
            Posture::Sit => sway(body, &mut self.rng, t0, t1, &pose, Still::Seated, self.sway),
            Posture::LieBack | Posture::LieLeft | Posture::LieRight | Posture::Prone => {
                sway(body, &mut self.rng, t0, t1, &pose, Still::Lying, self.sway)
            }
            Posture::StandActive => self.stand_active(body, t0, t1),
            Posture::Walk => self.walk(body, t0, t1),
        }
    }

    /// Standing with activity: weight shifts, steps, bending/reaching, turns.
    fn stand_active(&mut self, body: &mut Body, t0: f64, t1: f64) {
        let r = &mut self.rng;
        let base = self.pose;
        let u = r.range(0.15, 1.0);
        let mut t = t0 + r.range(0.2, 1.0);
        let last = t1 - 1.2;
        loop {
            match r.weighted(&[0.25, 0.25, 0.15, 0.15, 0.2]) {
                0 => {
                    // Weight shift.
                    let d = r.range(0.8, 2.0);
                    if t + d > last {
                        break;
                    }
                    shift_hip(body, t, t + d, 0.0, r.sign() * r.range(0.02, 0.06) * u);
                    let lat = base.pel[1] + r.sign() * rad(r.range(1.0, 3.0)) * u;
                    move_angle(body, PEL + 1, t, t + d, lat);
                    t += d;
                }
                1 => {
                    // A step or two.
                    let d = r.range(0.7, 1.5);
                    if t + d > last {
                        break;
                    }
                    shift_hip(
                        body,
                        t,
                        t + d,
                        r.range(-0.3, 0.3) * u,
                        r.range(-0.2, 0.2) * u,
                    );
                    let psi = body.ch[HEADING].last_x() + rad(r.gauss(0.0, 20.0)) * u;
                    move_angle(body, HEADING, t, t + d, psi);
                    steps(body, r, t, t + d, 0.025 * u);
                    t += d;
                }
                2 => {
                    // Bend / reach and come back.
                    let dn = r.range(0.6, 1.5) / (0.5 + u);
                    let hold = r.range(0.3, 2.5);
                    if t + 2.0 * dn + hold > last {
                        break;
                    }
                    let depth = rad(r.range(10.0, 45.0)) * u;
                    let bent = Pose {
                        pel: [base.pel[0] + 0.45 * depth, base.pel[1], base.pel[2]],
                        trk: [
                            base.trk[0] + depth,
                            base.trk[1] + rad(r.gauss(0.0, 4.0)),
                            base.trk[2] + rad(r.gauss(0.0, 8.0)),
                        ],
                        thi: [base.thi[0] + 0.2 * depth, base.thi[1], base.thi[2]],
                        z: -0.3 * (1.0 - (0.2 * depth).cos()),
                    };
                    move_pose(body, t, t + dn, &bent);
                    move_pose(body, t + dn + hold, t + 2.0 * dn + hold, &base);
                    t += 2.0 * dn + hold;
                }
                3 => {
                    // Turn round with steps.
                    let dpsi = rad(r.range(30.0, 150.0)) * u * r.sign();
                    let d = 0.6 + dpsi.abs() / 2.0;
                    if t + d > last {
                        break;
                    }
                    let psi = body.ch[HEADING].last_x() + dpsi;
                    move_angle(body, HEADING, t, t + d, psi);
                    steps(body, r, t, t + d, 0.025 * u);
                    t += d;
                }
                _ => t += r.range(1.0, 4.0),
            }
            t += r.range(0.2, 1.0);
            if t > last {
                break;
            }
        }
        // Back to the plain standing pose by the end of the bout.
        let t_back = t.min(last).max(body.planned_end());
        move_pose(body, t_back, (t_back + 1.0).min(t1), &base);
    }

    /// Walking: gait oscillations at the step and stride frequencies, speed
    /// ramps at start and stop, turns on the way.
    fn walk(&mut self, body: &mut Body, t0: f64, t1: f64) {
        let r = &mut self.rng;
        let d = t1 - t0;
        let v = r.range(0.9, 1.5);
        let fstep = 1.55 + 0.35 * v + r.gauss(0.0, 0.04);
        let f = 0.5 * fstep;
        let k = v / 1.2;
        let ramp = r.range(1.0, 1.5).min(d / 3.0);
        body.ch[SPEED].move_to(t0, t0 + ramp, v);
        body.ch[SPEED].move_to(t1 - ramp, t1, 0.0);
        let o = |body: &mut Body, ch: usize, amp: f64, freq: f64, phase: f64| {
            osc(body, ch, t0, t1, ramp, amp, freq, phase);
        };
        let hp = -FRAC_PI_2; // sin(x - π/2) = -cos(x): extreme at heel strike
        o(body, HIP + 2, 0.017 * k, fstep, hp);
        // Harmonics in phase at heel strike: sharp impacts, flat troughs.
        o(body, HIP + 2, 0.0011 * k, 2.0 * fstep, hp);
        o(body, HIP + 2, 0.0004 * k, 3.0 * fstep, hp);
        o(body, HIP + 2, 0.0002 * k, 4.0 * fstep, hp);
        o(body, HIP + 1, 0.02 * k, f, PI);
        o(body, SPEED, 0.07 * k, fstep, FRAC_PI_2 + 0.5);
        o(body, SPEED, 0.02 * k, 2.0 * fstep, FRAC_PI_2 + 1.0);
        o(body, PEL, rad(2.0) * k, fstep, 0.3);
        o(body, PEL + 1, rad(3.5) * k, f, 0.0);
        o(body, PEL + 2, rad(4.5) * k, f, FRAC_PI_2);
        o(body, TRK, rad(0.6) * k, fstep, 0.6);
        o(body, TRK + 1, rad(1.2) * k, f, 0.2);
        o(body, TRK + 2, rad(2.0) * k, f, -FRAC_PI_2);
        o(body, THI, rad(20.0) * k.sqrt(), f, FRAC_PI_2);
        o(body, THI, rad(3.0), 2.0 * f, 0.4);
        o(body, THI + 1, rad(2.0), f, 0.0);
        o(body, THI + 2, rad(4.0), f, 0.3);
        // Turns on the way.
        let mut t = t0 + ramp + r.range(2.0, 10.0);
        while t < t1 - ramp - 2.0 {
            let big = r.chance(0.15);
            let dpsi = r.sign()
                * rad(if big {
                    r.range(120.0, 180.0)
                } else {
                    r.range(15.0, 120.0)
                });
            let dt = 0.8 + dpsi.abs() / 1.2;
            if t + dt > t1 - ramp {
                break;
            }
            let psi = body.ch[HEADING].last_x() + dpsi;
            move_angle(body, HEADING, t, t + dt, psi);
            t += dt + r.range(3.0, 20.0);
        }
    }
}
