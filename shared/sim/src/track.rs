//! Smooth scalar trajectories with exact first and second derivatives.
//!
//! A [`Track`] is a chain of minimum-jerk (quintic) moves between knots (zero
//! velocity and acceleration at every knot, so the chain is C2) plus a sum of
//! enveloped sinusoids. Everything is analytic: the kinematics built on top is
//! exactly consistent (orientation, angular velocity, acceleration).

use std::collections::VecDeque;
use std::f64::consts::TAU;

/// Value, first and second time derivative of a scalar at one instant.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Jet {
    /// Value.
    pub p: f64,
    /// First derivative (per second).
    pub v: f64,
    /// Second derivative (per second squared).
    pub a: f64,
}

impl Jet {
    /// A constant.
    pub fn constant(p: f64) -> Self {
        Jet { p, v: 0.0, a: 0.0 }
    }
}

impl std::ops::Add for Jet {
    type Output = Jet;
    fn add(self, o: Jet) -> Jet {
        Jet {
            p: self.p + o.p,
            v: self.v + o.v,
            a: self.a + o.a,
        }
    }
}

/// Minimum-jerk step 0 -> 1 at u in [0, 1]: (s, ds/du, d2s/du2).
#[inline]
pub fn smoothstep5(u: f64) -> (f64, f64, f64) {
    if u <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    if u >= 1.0 {
        return (1.0, 0.0, 0.0);
    }
    let u2 = u * u;
    let u3 = u2 * u;
    let s = u3 * (10.0 - 15.0 * u + 6.0 * u2);
    let ds = 30.0 * u2 * (1.0 - 2.0 * u + u2);
    let dds = 60.0 * u * (1.0 - 3.0 * u + 2.0 * u2);
    (s, ds, dds)
}

/// A sinusoid `amp * E(t) * sin(2π f (t - t_on) + phase)` switched on and off
/// smoothly: `E` rises 0 -> 1 over `ramp` after `t_on` and falls back to 0
/// over `ramp` before `t_off` (minimum-jerk envelope, C2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Osc {
    /// Start of the envelope, s.
    pub t_on: f64,
    /// End of the envelope, s.
    pub t_off: f64,
    /// Envelope rise / fall time, s (clipped to half the window).
    pub ramp: f64,
    /// Amplitude.
    pub amp: f64,
    /// Frequency, Hz.
    pub freq: f64,
    /// Phase at `t_on`, rad.
    pub phase: f64,
}

impl Osc {
    #[inline]
    fn eval(&self, t: f64) -> Jet {
        if t <= self.t_on || t >= self.t_off {
            return Jet::default();
        }
        let ramp = self.ramp.min(0.5 * (self.t_off - self.t_on)).max(1e-6);
        let (e, de, dde) = if t < self.t_on + ramp {
            let (s, ds, dds) = smoothstep5((t - self.t_on) / ramp);
            (s, ds / ramp, dds / (ramp * ramp))
        } else if t > self.t_off - ramp {
            let (s, ds, dds) = smoothstep5((self.t_off - t) / ramp);
            (s, -ds / ramp, dds / (ramp * ramp))
        } else {
            (1.0, 0.0, 0.0)
        };
        let w = TAU * self.freq;
        let (sn, cs) = (w * (t - self.t_on) + self.phase).sin_cos();
        let f = sn;
        let df = w * cs;
        let ddf = -w * w * sn;
        Jet {
            p: self.amp * e * f,
            v: self.amp * (de * f + e * df),
            a: self.amp * (dde * f + 2.0 * de * df + e * ddf),
        }
    }
}

/// One scalar channel: knots joined by minimum-jerk moves, plus oscillators.
///
/// Knots must be appended in time order; evaluation times must not decrease
/// (old knots are dropped as time advances, so a track of any length streams).
#[derive(Debug, Clone)]
pub struct Track {
    knots: VecDeque<(f64, f64)>,
    osc: Vec<Osc>,
}

impl Track {
    /// A track resting at `x` from time `t`.
    pub fn new(t: f64, x: f64) -> Self {
        let mut knots = VecDeque::new();
        knots.push_back((t, x));
        Track {
            knots,
            osc: Vec::new(),
        }
    }

    /// The last knot `(t, x)`: where the planned part of the track ends.
    pub fn last(&self) -> (f64, f64) {
        // Invariant: never empty.
        self.knots.back().copied().unwrap_or((0.0, 0.0))
    }

    /// Value of the last knot.
    pub fn last_x(&self) -> f64 {
        self.last().1
    }

    /// Hold the last value until `t` (no-op if the track already reaches `t`).
    pub fn hold_until(&mut self, t: f64) {
        let (t_last, x) = self.last();
        if t > t_last + 1e-9 {
            self.knots.push_back((t, x));
        }
    }

    /// Hold until `t0`, then move smoothly to `x` at `t1`. If the track is
    /// already planned beyond `t0` the move starts at its end (same duration).
    pub fn move_to(&mut self, t0: f64, t1: f64, x: f64) {
        let (t_last, _) = self.last();
        let dur = (t1 - t0).max(1e-3);
        let t0 = t0.max(t_last);
        self.hold_until(t0);
        self.knots.push_back((t0 + dur, x));
    }

    /// Add an oscillator.
    pub fn add_osc(&mut self, o: Osc) {
        if o.amp != 0.0 && o.t_off > o.t_on {
            self.osc.push(o);
        }
    }

    /// Drop knots and oscillators that end before `t`.
    pub fn forget_before(&mut self, t: f64) {
        while self.knots.len() >= 2 && self.knots[1].0 <= t {
            self.knots.pop_front();
        }
        self.osc.retain(|o| o.t_off > t);
    }

    /// Value and derivatives at `t` (t must not decrease between calls).
    #[inline]
    pub fn eval(&mut self, t: f64) -> Jet {
        while self.knots.len() >= 2 && self.knots[1].0 <= t {
            self.knots.pop_front();
        }
        let (t0, x0) = self.knots[0];
        let mut j = if self.knots.len() >= 2 && t > t0 {
            let (t1, x1) = self.knots[1];
            let d = t1 - t0;
            let (s, ds, dds) = smoothstep5((t - t0) / d);
            let dx = x1 - x0;
            Jet {
                p: x0 + dx * s,
                v: dx * ds / d,
                a: dx * dds / (d * d),
            }
        } else {
            Jet::constant(x0)
        };
        for o in &self.osc {
            j = j + o.eval(t);
        }
        j
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Central differences of the value reproduce v and a.
    fn check_derivatives(mut make: impl FnMut() -> Track, t0: f64, t1: f64) {
        let h = 1e-4;
        let mut t = t0;
        while t < t1 {
            let jm = make().eval(t - h);
            let j = make().eval(t);
            let jp = make().eval(t + h);
            let v = (jp.p - jm.p) / (2.0 * h);
            let a = (jp.p - 2.0 * j.p + jm.p) / (h * h);
            assert!((v - j.v).abs() < 1e-5 * (1.0 + j.v.abs()), "v at {t}");
            assert!((a - j.a).abs() < 1e-3 * (1.0 + j.a.abs()), "a at {t}");
            let vv = (jp.v - jm.v) / (2.0 * h);
            assert!((vv - j.a).abs() < 1e-5 * (1.0 + j.a.abs()), "dv at {t}");
            t += 0.0137;
        }
    }

    fn sample_track() -> Track {
        let mut tr = Track::new(0.0, 0.0);
        tr.move_to(0.5, 1.2, 2.0);
        tr.move_to(1.5, 2.0, -1.0);
        tr.add_osc(Osc {
            t_on: 0.3,
            t_off: 2.5,
            ramp: 0.4,
            amp: 0.3,
            freq: 1.7,
            phase: 0.4,
        });
        tr
    }

    #[test]
    fn derivatives_are_exact() {
        check_derivatives(sample_track, 0.01, 3.0);
    }

    #[test]
    fn holds_are_exactly_still() {
        let mut tr = sample_track();
        let j = tr.eval(2.7);
        assert_eq!(j, Jet::constant(-1.0));
    }

    #[test]
    fn move_to_starts_after_planned_end() {
        let mut tr = Track::new(0.0, 0.0);
        tr.move_to(0.0, 1.0, 1.0);
        tr.move_to(0.5, 1.0, 2.0); // overlaps: starts at 1.0, lasts 0.5
        assert_eq!(tr.last(), (1.5, 2.0));
    }
}
