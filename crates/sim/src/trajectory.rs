//! Routes (smoothed centre lines), per-day driving plans and the resulting timelines.
//!
//! A [`Route`] is the road centre line, sampled every [`ROUTE_STEP_M`] by arc length.
//! A [`DayPlan`] drives pieces of it (a reversed piece is the opposite direction, in the
//! other lane) with its own speed profile, stops and lateral offset; [`Timeline`] turns
//! the plan into vehicle poses sampled every [`TIMELINE_DT_S`], interpolated at any time.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Arc-length step of a route's samples, metres.
pub const ROUTE_STEP_M: f64 = 0.5;
/// Time step of a timeline's knots, seconds.
pub const TIMELINE_DT_S: f64 = 0.01;
/// Half the distance between the two lanes' centres, metres (vehicles keep right).
pub const LANE_HALF_M: f64 = 1.75;

/// A planar vehicle pose in the preset's local frame: x east, y north, yaw counter-clockwise
/// from east.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

/// Wraps an angle to (-π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a <= -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

/// A road centre line sampled every [`ROUTE_STEP_M`].
#[derive(Clone, Debug)]
pub struct Route {
    pts: Vec<[f64; 2]>,
    heading: Vec<f64>,
}

impl Route {
    /// Builds a route through `waypoints` (local metres): straight legs with an optional
    /// lateral wiggle (amplitude, wavelength in metres), corners rounded by a moving average
    /// over `smooth_m`.
    pub fn from_waypoints(
        waypoints: &[[f64; 2]],
        wiggle: (f64, f64),
        smooth_m: f64,
        rng: &mut ChaCha8Rng,
    ) -> Route {
        // 1 m dense polyline with wiggle.
        let mut dense: Vec<[f64; 2]> = Vec::new();
        for w in waypoints.windows(2) {
            let (a, b) = (w[0], w[1]);
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len = (dx * dx + dy * dy).sqrt();
            if len < 1e-6 {
                continue;
            }
            let (ux, uy) = (dx / len, dy / len);
            let n = len.ceil() as usize;
            let phase: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            for i in 0..n {
                let s = i as f64 * len / n as f64;
                // Wiggle vanishes at both ends of the leg so corners stay put.
                let env = (std::f64::consts::PI * s / len).sin();
                let off = if wiggle.1 > 0.0 {
                    wiggle.0 * env * (std::f64::consts::TAU * s / wiggle.1 + phase).sin()
                } else {
                    0.0
                };
                dense.push([a[0] + ux * s - uy * off, a[1] + uy * s + ux * off]);
            }
        }
        if let Some(last) = waypoints.last() {
            dense.push(*last);
        }
        // Moving average rounds the corners.
        let half = (smooth_m / 2.0).round().max(0.0) as usize;
        let smooth: Vec<[f64; 2]> = if half > 0 && dense.len() > 2 * half + 1 {
            let mut out = Vec::with_capacity(dense.len());
            for i in 0..dense.len() {
                let lo = i.saturating_sub(half);
                let hi = (i + half).min(dense.len() - 1);
                let k = (hi - lo + 1) as f64;
                let (mut sx, mut sy) = (0.0, 0.0);
                for p in &dense[lo..=hi] {
                    sx += p[0];
                    sy += p[1];
                }
                out.push([sx / k, sy / k]);
            }
            out
        } else {
            dense
        };
        Route::resample(&smooth)
    }

    /// Resamples a polyline every [`ROUTE_STEP_M`] of arc length.
    fn resample(poly: &[[f64; 2]]) -> Route {
        let mut pts = Vec::new();
        if let Some(first) = poly.first() {
            pts.push(*first);
        }
        let mut carry = 0.0;
        for w in poly.windows(2) {
            let (a, b) = (w[0], w[1]);
            let seg = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
            let mut s = ROUTE_STEP_M - carry;
            while s <= seg {
                let f = s / seg;
                pts.push([a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f]);
                s += ROUTE_STEP_M;
            }
            carry = seg - (s - ROUTE_STEP_M);
        }
        if pts.len() < 2 {
            let p = pts.first().copied().unwrap_or([0.0, 0.0]);
            pts = vec![p, [p[0] + ROUTE_STEP_M, p[1]]];
        }
        let n = pts.len();
        let heading = (0..n)
            .map(|i| {
                let (a, b) = (pts[i.saturating_sub(2)], pts[(i + 2).min(n - 1)]);
                (b[1] - a[1]).atan2(b[0] - a[0])
            })
            .collect();
        Route { pts, heading }
    }

    /// Length in metres.
    pub fn length(&self) -> f64 {
        (self.pts.len() - 1) as f64 * ROUTE_STEP_M
    }

    /// The samples (every [`ROUTE_STEP_M`]).
    pub fn points(&self) -> &[[f64; 2]] {
        &self.pts
    }

    /// Position and heading at arc length `s` (clamped to the route).
    pub fn at(&self, s: f64) -> ([f64; 2], f64) {
        let f = (s / ROUTE_STEP_M).clamp(0.0, (self.pts.len() - 1) as f64);
        let i = (f.floor() as usize).min(self.pts.len() - 2);
        let t = f - i as f64;
        let (a, b) = (self.pts[i], self.pts[i + 1]);
        let h0 = self.heading[i];
        let dh = wrap_angle(self.heading[i + 1] - h0);
        (
            [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t],
            wrap_angle(h0 + dh * t),
        )
    }

    /// The part of the route between arc lengths `s0` and `s0 + len`.
    pub fn sub(&self, s0: f64, len: f64) -> Route {
        let i0 = ((s0 / ROUTE_STEP_M).floor().max(0.0) as usize).min(self.pts.len() - 2);
        let i1 = (((s0 + len) / ROUTE_STEP_M).ceil() as usize).clamp(i0 + 1, self.pts.len() - 1);
        Route {
            pts: self.pts[i0..=i1].to_vec(),
            heading: self.heading[i0..=i1].to_vec(),
        }
    }

    /// Curvature magnitude (1/m) at sample `i`.
    fn curvature(&self, i: usize) -> f64 {
        let n = self.pts.len();
        let (a, b) = (i.saturating_sub(4), (i + 4).min(n - 1));
        if b <= a {
            return 0.0;
        }
        wrap_angle(self.heading[b] - self.heading[a]).abs() / ((b - a) as f64 * ROUTE_STEP_M)
    }
}

/// A stop on one piece: arc length within the route and dwell time.
#[derive(Clone, Copy, Debug)]
pub struct Stop {
    pub s: f64,
    pub dwell_s: f64,
}

/// One traversal's driving plan.
#[derive(Clone, Debug)]
pub struct DayPlan {
    /// Pieces `(from, to)` in route arc length; `to < from` drives the opposite direction.
    pub pieces: Vec<(f64, f64)>,
    /// Stops (traffic lights, the deliberate stand-still).
    pub stops: Vec<Stop>,
    /// Cruise speed, m/s.
    pub cruise: f64,
    /// Relative amplitude of the slow cruise-speed variation.
    pub speed_variation: f64,
    /// Lateral offset from the lane centre: mean, amplitude (metres), wavelength (metres).
    pub lateral: (f64, f64, f64),
    /// Random phases of the speed and offset variations.
    pub phases: (f64, f64),
    /// Time spent turning around between pieces, seconds.
    pub uturn_s: f64,
}

/// Poses every [`TIMELINE_DT_S`] from time 0.
#[derive(Clone, Debug)]
pub struct Timeline {
    knots: Vec<Pose2>,
}

const ACCEL: f64 = 1.2;
const LATERAL_ACCEL: f64 = 1.5;

impl Timeline {
    /// Drives `plan` along `route`.
    pub fn drive(route: &Route, plan: &DayPlan) -> Timeline {
        let mut knots: Vec<Pose2> = Vec::new();
        let mut driven = 0.0; // metres driven so far (for the slow variations)
        for (pi, &(from, to)) in plan.pieces.iter().enumerate() {
            let dir = if to >= from { 1.0 } else { -1.0 };
            let n = (((to - from).abs()) / ROUTE_STEP_M).floor() as usize;
            if n < 2 {
                continue;
            }
            let s_at = |k: usize| from + dir * k as f64 * ROUTE_STEP_M;
            // Speed limit per node.
            let mut v: Vec<f64> = (0..=n)
                .map(|k| {
                    let s = s_at(k);
                    let i = (s / ROUTE_STEP_M).round() as usize;
                    let kappa = route.curvature(i.min(route.pts.len() - 1));
                    let d = driven + k as f64 * ROUTE_STEP_M;
                    let vc = plan.cruise
                        * (1.0
                            + plan.speed_variation
                                * (d / 420.0 * std::f64::consts::TAU + plan.phases.0).sin());
                    vc.min((LATERAL_ACCEL / kappa.max(1e-6)).sqrt()).max(1.0)
                })
                .collect();
            let mut dwell = vec![0.0; n + 1];
            for st in &plan.stops {
                let k = ((st.s - from) * dir / ROUTE_STEP_M).round();
                if k >= 1.0 && (k as usize) < n {
                    v[k as usize] = 0.0;
                    dwell[k as usize] += st.dwell_s;
                }
            }
            v[0] = 0.0;
            v[n] = 0.0;
            for k in (0..n).rev() {
                v[k] = v[k].min((v[k + 1] * v[k + 1] + 2.0 * ACCEL * ROUTE_STEP_M).sqrt());
            }
            for k in 1..=n {
                v[k] = v[k].min((v[k - 1] * v[k - 1] + 2.0 * ACCEL * ROUTE_STEP_M).sqrt());
            }
            // Node times.
            let mut t_nodes = Vec::with_capacity(n + 1);
            let mut t = 0.0;
            for k in 0..=n {
                if k > 0 {
                    let vm = 0.5 * (v[k - 1] + v[k]);
                    t += if vm > 0.05 {
                        ROUTE_STEP_M / vm
                    } else {
                        (2.0 * ROUTE_STEP_M / ACCEL).sqrt()
                    };
                }
                t_nodes.push((t, k as f64));
                if dwell[k] > 0.0 {
                    t += dwell[k];
                    t_nodes.push((t, k as f64));
                }
            }
            let pose_at_k = |kf: f64| -> Pose2 {
                let s = from + dir * kf * ROUTE_STEP_M;
                let (p, h) = route.at(s);
                let d = driven + kf * ROUTE_STEP_M;
                let lat = plan.lateral.0
                    + plan.lateral.1
                        * (d / plan.lateral.2.max(1.0) * std::f64::consts::TAU + plan.phases.1)
                            .sin();
                // Keep right of the travel direction: the left normal is (-sin, cos).
                let yaw = if dir > 0.0 {
                    h
                } else {
                    wrap_angle(h + std::f64::consts::PI)
                };
                let off = -(LANE_HALF_M + lat);
                Pose2 {
                    x: p[0] - yaw.sin() * off,
                    y: p[1] + yaw.cos() * off,
                    yaw,
                }
            };
            // Turn around between pieces.
            if pi > 0 {
                if let Some(&last) = knots.last() {
                    let first = pose_at_k(0.0);
                    let steps = (plan.uturn_s / TIMELINE_DT_S).round().max(1.0) as usize;
                    let dyaw = wrap_angle(first.yaw - last.yaw);
                    for j in 1..=steps {
                        let f = j as f64 / steps as f64;
                        let f = 0.5 - 0.5 * (std::f64::consts::PI * f).cos();
                        knots.push(Pose2 {
                            x: last.x + (first.x - last.x) * f,
                            y: last.y + (first.y - last.y) * f,
                            yaw: wrap_angle(last.yaw + dyaw * f),
                        });
                    }
                }
            }
            // Resample node times to knots.
            let t_end = t;
            let steps = (t_end / TIMELINE_DT_S).floor() as usize;
            let mut j = 0;
            for q in 0..=steps {
                let tq = q as f64 * TIMELINE_DT_S;
                while j + 1 < t_nodes.len() && t_nodes[j + 1].0 < tq {
                    j += 1;
                }
                let kf = if j + 1 < t_nodes.len() {
                    let (ta, ka) = t_nodes[j];
                    let (tb, kb) = t_nodes[j + 1];
                    if tb - ta > 1e-9 {
                        ka + (kb - ka) * ((tq - ta) / (tb - ta)).clamp(0.0, 1.0)
                    } else {
                        kb
                    }
                } else {
                    n as f64
                };
                knots.push(pose_at_k(kf));
            }
            driven += n as f64 * ROUTE_STEP_M;
        }
        if knots.is_empty() {
            knots.push(Pose2 {
                x: 0.0,
                y: 0.0,
                yaw: 0.0,
            });
        }
        Timeline { knots }
    }

    /// The longest time span (seconds from time zero) during which the vehicle does not
    /// move, if it ever stands still for more than one knot interval.
    pub fn longest_standstill(&self) -> Option<(f64, f64)> {
        let mut best: Option<(usize, usize)> = None;
        let mut start = 0;
        for i in 1..=self.knots.len() {
            let moving = i == self.knots.len() || {
                let (a, b) = (&self.knots[i - 1], &self.knots[i]);
                (a.x - b.x).hypot(a.y - b.y) > 1e-9
            };
            if moving {
                let run = (start, i - 1);
                if run.1 > run.0 && best.is_none_or(|b| run.1 - run.0 > b.1 - b.0) {
                    best = Some(run);
                }
                start = i;
            }
        }
        best.map(|(a, b)| (a as f64 * TIMELINE_DT_S, b as f64 * TIMELINE_DT_S))
    }

    /// Duration in seconds.
    pub fn duration(&self) -> f64 {
        (self.knots.len() - 1) as f64 * TIMELINE_DT_S
    }

    /// Pose at time `t` seconds (clamped), linearly interpolated.
    pub fn pose(&self, t: f64) -> Pose2 {
        let f = (t / TIMELINE_DT_S).clamp(0.0, (self.knots.len() - 1) as f64);
        let i = (f.floor() as usize).min(self.knots.len().saturating_sub(2));
        let Some(b) = self.knots.get(i + 1) else {
            return self.knots[0];
        };
        let a = self.knots[i];
        let w = f - i as f64;
        Pose2 {
            x: a.x + (b.x - a.x) * w,
            y: a.y + (b.y - a.y) * w,
            yaw: wrap_angle(a.yaw + wrap_angle(b.yaw - a.yaw) * w),
        }
    }

    /// Forward speed at time `t` (m/s), by finite difference.
    pub fn velocity(&self, t: f64) -> [f64; 2] {
        let (a, b) = (self.pose(t - 0.05), self.pose(t + 0.05));
        [(b.x - a.x) / 0.1, (b.y - a.y) / 0.1]
    }

    /// The knots (every [`TIMELINE_DT_S`]).
    pub fn knots(&self) -> &[Pose2] {
        &self.knots
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn square() -> Route {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        Route::from_waypoints(
            &[[0.0, 0.0], [200.0, 0.0], [200.0, 200.0]],
            (0.0, 0.0),
            10.0,
            &mut rng,
        )
    }

    #[test]
    fn route_is_evenly_sampled_and_rounded() {
        let r = square();
        assert!((r.length() - 400.0).abs() < 10.0, "{}", r.length());
        for w in r.points().windows(2) {
            let d = ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt();
            assert!((d - ROUTE_STEP_M).abs() < 0.02, "step {d}");
        }
        let (_, h0) = r.at(10.0);
        let (_, h1) = r.at(r.length() - 10.0);
        assert!(h0.abs() < 0.01 && (h1 - std::f64::consts::FRAC_PI_2).abs() < 0.01);
    }

    #[test]
    fn timeline_stops_reverses_and_keeps_right() {
        let r = square();
        let plan = DayPlan {
            pieces: vec![(0.0, 150.0), (150.0, 100.0), (100.0, 390.0)],
            stops: vec![Stop {
                s: 50.0,
                dwell_s: 10.0,
            }],
            cruise: 10.0,
            speed_variation: 0.0,
            lateral: (0.0, 0.0, 100.0),
            phases: (0.0, 0.0),
            uturn_s: 4.0,
        };
        let tl = Timeline::drive(&r, &plan);
        // Standing still somewhere for ~10 s.
        let k = tl.knots();
        let mut longest = 0usize;
        let mut run = 0usize;
        for w in k.windows(2) {
            if ((w[1].x - w[0].x).powi(2) + (w[1].y - w[0].y).powi(2)).sqrt() < 1e-6 {
                run += 1;
                longest = longest.max(run);
            } else {
                run = 0;
            }
        }
        assert!(longest as f64 * TIMELINE_DT_S > 9.0, "{longest}");
        // ... and `longest_standstill` finds that very stop (at s = 50 m).
        let (a, b) = tl.longest_standstill().unwrap();
        assert!(
            (b - a - longest as f64 * TIMELINE_DT_S).abs() < 1e-9,
            "{a}..{b}"
        );
        let p = tl.pose(0.5 * (a + b));
        let stop_x = r.at(50.0).0[0];
        assert!(
            (p.x - stop_x).abs() < 0.3 && (p.y + LANE_HALF_M).abs() < 1e-6,
            "{p:?} vs stop at x = {stop_x}"
        );
        assert!(tl.pose(a - 1.0).x < p.x && tl.pose(b + 1.0).x > p.x);
        // Driving east in the right lane means y = -1.75.
        let east: Vec<&Pose2> = k.iter().filter(|p| p.x > 20.0 && p.x < 90.0).collect();
        assert!(east.iter().all(|p| (p.y + LANE_HALF_M).abs() < 1e-6));
        // Some stretch drives west (the reversed piece) in the other lane.
        assert!(k
            .iter()
            .any(|p| (p.yaw.abs() - std::f64::consts::PI).abs() < 0.01
                && (p.y - LANE_HALF_M).abs() < 1e-6));
        // No knot jumps more than a 12 m/s vehicle could move.
        for w in k.windows(2) {
            let d = ((w[1].x - w[0].x).powi(2) + (w[1].y - w[0].y).powi(2)).sqrt();
            assert!(d < 0.2, "jump {d}");
        }
    }
}
