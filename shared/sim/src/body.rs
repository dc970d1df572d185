//! The body model: smooth channels (heading, segment angles, hip translation)
//! and the exact kinematics of a sensor on the trunk, pelvis or thigh.
//!
//! World frame: X forward at heading 0, Y left, Z up. Body/segment frames: x
//! cranial, y forward, z left. Each segment's orientation is
//! `Rz(heading) · R0 · Rz(flex) · Ry(lat) · Rx(twist)` (R0 maps the upright
//! segment's axes onto the world's), so `flex > 0` tilts the cranial axis
//! forward, `lat > 0` tilts it to the right and `twist` turns about it. The
//! thigh's flex channel holds the hip flexion angle (knee forward), applied as
//! `-flex` because its cranial axis then tilts backwards.
//!
//! The sensor sits at the end of a chain of lever arms from the hip centre
//! (pelvis link, then the segment's link). Its acceleration is exact:
//! hip acceleration + Σ (α × r + ω × (ω × r)) over the links, with ω and α
//! computed analytically from the channels' first and second derivatives.

use crate::config::Segment;
use crate::math::{post_rotate, Axis, M3, V3};
use crate::rng::Rng;
use crate::track::{Jet, Track};

/// Channel index: heading (rad, about world Z).
pub const HEADING: usize = 0;
/// Pelvis flexion (anterior tilt), lateral bend, twist (rad).
pub const PEL: usize = 1;
/// Trunk flexion, lateral bend, twist (rad), absolute (not relative to pelvis).
pub const TRK: usize = 4;
/// Thigh hip-flexion, abduction, rotation (rad), absolute.
pub const THI: usize = 7;
/// Hip centre displacement in the heading frame (fwd, left, up; m): gait
/// oscillations and vertical level (standing 0, sitting ~ -0.45).
pub const HIP: usize = 10;
/// Hip centre horizontal displacement in the world frame (X, Y; m):
/// postural steps, stepping back to a chair.
pub const WORLD: usize = 13;
/// Walking speed along the heading (m/s).
pub const SPEED: usize = 15;
/// Number of channels.
pub const N_CH: usize = 16;

/// Lever arms of the sensor chains (segment frames, m).
#[derive(Debug, Clone, Copy)]
pub struct Geometry {
    /// Hip centre -> sacral sensor (pelvis frame).
    pub sacrum: V3,
    /// Hip centre -> L5/S1 (pelvis frame).
    pub l5: V3,
    /// L5/S1 -> T4/T5 sensor (trunk frame).
    pub t4: V3,
    /// Hip centre -> right hip joint (pelvis frame).
    pub hip_joint: V3,
    /// Right hip joint -> lateral mid-thigh sensor (thigh frame).
    pub thigh: V3,
}

impl Geometry {
    /// A subject of random size (about ±8 %).
    pub fn random(rng: &mut Rng) -> Self {
        let k = rng.gauss_clip(1.0, 0.05, 0.88, 1.12);
        let s = |x: f64, y: f64, z: f64| V3::new(x, y, z) * k;
        Geometry {
            sacrum: s(0.05, -0.07, 0.0),
            l5: s(0.10, -0.05, 0.0),
            t4: s(0.37, -0.09, 0.0),
            hip_joint: s(0.0, 0.0, -0.09),
            thigh: s(-0.23, 0.0, -0.07),
        }
    }
}

/// Upright segment axes in the heading frame: x -> Z, y -> X, z -> Y.
fn r0() -> M3 {
    M3::new(0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0)
}

/// Orientation (segment -> world), angular velocity and acceleration (world).
#[derive(Debug, Clone, Copy)]
pub struct Frame {
    /// Rotation matrix, segment -> world.
    pub r: M3,
    /// Angular velocity, world frame, rad/s.
    pub w: V3,
    /// Angular acceleration, world frame, rad/s^2.
    pub al: V3,
}

impl Frame {
    /// The world frame, at rest.
    fn world() -> Frame {
        Frame {
            r: M3::identity(),
            w: V3::zeros(),
            al: V3::zeros(),
        }
    }

    /// This frame followed by a rotation about its own `axis` by the angle `q`.
    #[inline]
    fn rotate(&self, axis: Axis, q: Jet) -> Frame {
        let k: V3 = self.r.column(axis as usize).into_owned();
        let w = self.w + k * q.v;
        let al = self.al + k * q.a + self.w.cross(&k) * q.v;
        let (s, c) = q.p.sin_cos();
        Frame {
            r: post_rotate(&self.r, axis, s, c),
            w,
            al,
        }
    }

    /// Acceleration of a point fixed at `r` (frame coordinates) relative to
    /// the frame's origin, world frame: α × r + ω × (ω × r).
    #[inline]
    fn lever(&self, r: V3) -> V3 {
        let rw = self.r * r;
        self.al.cross(&rw) + self.w.cross(&self.w.cross(&rw))
    }
}

/// Kinematic state of the sensor's segment at one instant.
#[derive(Debug, Clone, Copy)]
pub struct Kin {
    /// Segment frame (orientation, angular velocity, angular acceleration).
    pub seg: Frame,
    /// Acceleration of the sensor point, world frame, m/s^2.
    pub acc: V3,
}

/// All channels of one subject.
#[derive(Debug, Clone)]
pub struct Body {
    /// The channels, indexed by the constants above.
    pub ch: Vec<Track>,
}

impl Body {
    /// A body standing still at time `t` with the given initial values.
    pub fn new(t: f64, init: &[f64; N_CH]) -> Self {
        Body {
            ch: init.iter().map(|&x| Track::new(t, x)).collect(),
        }
    }

    /// Drop planned history before `t` on all channels.
    pub fn forget_before(&mut self, t: f64) {
        for c in &mut self.ch {
            c.forget_before(t);
        }
    }

    /// Hold every channel until `t`.
    pub fn hold_all(&mut self, t: f64) {
        for c in &mut self.ch {
            c.hold_until(t);
        }
    }

    /// Latest planned end time over all channels.
    pub fn planned_end(&self) -> f64 {
        self.ch.iter().map(|c| c.last().0).fold(f64::MIN, f64::max)
    }

    fn segment_frame(&mut self, base: &Frame, first: usize, t: f64, thigh: bool) -> Frame {
        let mut flex = self.ch[first].eval(t);
        if thigh {
            flex = Jet {
                p: -flex.p,
                v: -flex.v,
                a: -flex.a,
            };
        }
        let lat = self.ch[first + 1].eval(t);
        let twist = self.ch[first + 2].eval(t);
        base.rotate(Axis::Z, flex)
            .rotate(Axis::Y, lat)
            .rotate(Axis::X, twist)
    }

    /// Exact kinematics of the sensor on `seg` at time `t` (t must not
    /// decrease between calls).
    pub fn kinematics(&mut self, seg: Segment, geo: &Geometry, t: f64) -> Kin {
        let psi = self.ch[HEADING].eval(t);
        let heading = Frame::world().rotate(Axis::Z, psi);
        let base = Frame {
            r: heading.r * r0(),
            ..heading
        };

        // Hip centre: heading-frame displacement d (rotating frame), world
        // displacement, walking progression s along the heading.
        let dx = self.ch[HIP].eval(t);
        let dy = self.ch[HIP + 1].eval(t);
        let dz = self.ch[HIP + 2].eval(t);
        let wx = self.ch[WORLD].eval(t);
        let wy = self.ch[WORLD + 1].eval(t);
        let s = self.ch[SPEED].eval(t);
        let (w, wd) = (psi.v, psi.a);
        // d'' + 2 Ω × d' + Ω' × d + Ω × (Ω × d) + (s', s ψ', 0), Ω = ψ' Z
        let local = V3::new(
            dx.a - 2.0 * w * dy.v - wd * dy.p - w * w * dx.p + s.v,
            dy.a + 2.0 * w * dx.v + wd * dx.p - w * w * dy.p + s.p * w,
            dz.a,
        );
        let hip = heading.r * local + V3::new(wx.a, wy.a, 0.0);

        let pelvis = self.segment_frame(&base, PEL, t, false);
        let (seg_frame, acc) = match seg {
            Segment::Pelvis => (pelvis, hip + pelvis.lever(geo.sacrum)),
            Segment::Trunk => {
                let trunk = self.segment_frame(&base, TRK, t, false);
                let a = hip + pelvis.lever(geo.l5) + trunk.lever(geo.t4);
                (trunk, a)
            }
            Segment::Thigh => {
                let thigh = self.segment_frame(&base, THI, t, true);
                let a = hip + pelvis.lever(geo.hip_joint) + thigh.lever(geo.thigh);
                (thigh, a)
            }
        };
        Kin {
            seg: seg_frame,
            acc,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::Osc;

    fn moving_body() -> Body {
        let mut b = Body::new(0.0, &[0.0; N_CH]);
        b.ch[HEADING].move_to(0.2, 1.0, 1.2);
        b.ch[PEL].move_to(0.1, 0.9, 0.5);
        b.ch[PEL + 1].move_to(0.3, 0.8, -0.2);
        b.ch[PEL + 2].move_to(0.0, 1.1, 0.3);
        b.ch[TRK].move_to(0.0, 0.7, 1.1);
        b.ch[TRK + 1].move_to(0.2, 0.9, 0.2);
        b.ch[TRK + 2].move_to(0.4, 1.2, -0.4);
        b.ch[THI].move_to(0.1, 0.8, 1.0);
        b.ch[HIP].move_to(0.0, 0.9, 0.1);
        b.ch[HIP + 1].move_to(0.2, 0.9, -0.05);
        b.ch[HIP + 2].move_to(0.3, 1.0, -0.3);
        b.ch[WORLD].move_to(0.1, 1.0, 0.4);
        b.ch[SPEED].move_to(0.0, 1.0, 1.3);
        b.ch[HIP + 2].add_osc(Osc {
            t_on: 0.0,
            t_off: 1.3,
            ramp: 0.3,
            amp: 0.02,
            freq: 2.0,
            phase: 0.0,
        });
        b
    }

    /// Position of the sensor by brute force: integrate nothing, just compose
    /// the chain at time t (walking progression integrated numerically).
    fn position(seg: Segment, geo: &Geometry, t: f64) -> V3 {
        let mut b = moving_body();
        // Progression: ∫ s(τ) (cos ψ, sin ψ) dτ, fine Simpson.
        let n = 4000;
        let h = t / n as f64;
        let mut prog = V3::zeros();
        let mut b2 = moving_body();
        for i in 0..=n {
            let tau = i as f64 * h;
            let s = b2.ch[SPEED].eval(tau).p;
            let psi = b2.ch[HEADING].eval(tau).p;
            let wgt = if i == 0 || i == n {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            prog += V3::new(psi.cos(), psi.sin(), 0.0) * (wgt * s * h / 3.0);
        }
        let psi = b.ch[HEADING].eval(t).p;
        let heading = Frame::world().rotate(Axis::Z, Jet::constant(psi));
        let d = V3::new(
            b.ch[HIP].eval(t).p,
            b.ch[HIP + 1].eval(t).p,
            b.ch[HIP + 2].eval(t).p,
        );
        let hip =
            heading.r * d + prog + V3::new(b.ch[WORLD].eval(t).p, b.ch[WORLD + 1].eval(t).p, 0.0);
        let k = b.kinematics(Segment::Pelvis, geo, t);
        let pel = k.seg.r;
        match seg {
            Segment::Pelvis => hip + pel * geo.sacrum,
            Segment::Trunk => {
                let mut b3 = moving_body();
                let tr = b3.kinematics(Segment::Trunk, geo, t).seg.r;
                hip + pel * geo.l5 + tr * geo.t4
            }
            Segment::Thigh => {
                let mut b3 = moving_body();
                let th = b3.kinematics(Segment::Thigh, geo, t).seg.r;
                hip + pel * geo.hip_joint + th * geo.thigh
            }
        }
    }

    #[test]
    fn acceleration_is_second_derivative_of_position() {
        let geo = Geometry::random(&mut Rng::new(1));
        for seg in [Segment::Trunk, Segment::Pelvis, Segment::Thigh] {
            for &t in &[0.35, 0.6, 0.85, 1.05] {
                let h = 1e-3;
                let pm = position(seg, &geo, t - h);
                let p0 = position(seg, &geo, t);
                let pp = position(seg, &geo, t + h);
                let fd = ((pp - p0) + (pm - p0)) * (1.0 / (h * h));
                let a = moving_body().kinematics(seg, &geo, t).acc;
                let e = (fd - a).norm();
                assert!(
                    e < 2e-3 * (1.0 + a.norm()),
                    "{seg:?} t={t} fd={fd:?} a={a:?}"
                );
            }
        }
    }

    #[test]
    fn angular_velocity_matches_rotation_rate() {
        // R' = [ω]× R  ->  ω from finite differences of R.
        let geo = Geometry::random(&mut Rng::new(2));
        for seg in [Segment::Trunk, Segment::Pelvis, Segment::Thigh] {
            let t = 0.7;
            let h = 1e-5;
            let rm = moving_body().kinematics(seg, &geo, t - h).seg.r;
            let rp = moving_body().kinematics(seg, &geo, t + h).seg.r;
            let k = moving_body().kinematics(seg, &geo, t);
            let rd = (rp - rm) / (2.0 * h);
            // W = R' R^T
            let wm = rd * k.seg.r.transpose();
            let w = [wm[(2, 1)], wm[(0, 2)], wm[(1, 0)]];
            for i in 0..3 {
                assert!(
                    (w[i] - k.seg.w[i]).abs() < 1e-6,
                    "{seg:?} {w:?} {:?}",
                    k.seg.w
                );
            }
        }
    }
}
