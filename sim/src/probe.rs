//! Probe physics of the contract: the tip travels along the arm's line, passes through canopy
//! (about 2 N of drag) and water (no force), and pushes 0.02 m into the first support it meets,
//! unless that support lies more than 0.15 m below the visible surface (then it stops there and
//! reads what it touches: the canopy's drag, or nothing in water).
//!
//! A probe lasts 3 s in three equal phases: approach (the tip moves to the surface), push (the
//! push depth ramps up) and hold (full push). The hold phase is where the agent's sliding window
//! reads `F_ext`: on the default 5000 N/m ground it averages 100 N.

use crate::rng::Rng;
use crate::scenario::{ProbeSpec, Surface};
use crate::world::World;

/// Where and how the tip met the terrain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Contact {
    /// The tip pushes into support of this stiffness; `through_canopy` adds the canopy's drag.
    Support {
        point_m: [f64; 3],
        stiffness_n_per_m: f64,
        through_canopy: bool,
    },
    /// The support lay too deep below the visible surface; the tip stopped inside this surface.
    Stopped { point_m: [f64; 3], inside: Surface },
    /// Nothing within the tip's travel.
    Nothing,
}

/// Step of the search along the tip's line; the crossing is then refined by bisection.
const SEARCH_STEP_M: f64 = 0.002;
/// Tolerance on the 0.15 m rule, so that a canopy of exactly 0.15 m counts as reachable whatever
/// the rounding of `(ground + 0.15) - ground`.
const DEPTH_TOLERANCE_M: f64 = 1e-6;

/// Finds what the tip meets on the line `origin + t * dir` (world frame, `dir` unit) for
/// `t` in `0..max_travel_m`.
pub fn find_contact(
    world: &World,
    spec: &ProbeSpec,
    origin: [f64; 3],
    dir: [f64; 3],
    max_travel_m: f64,
) -> Contact {
    let at = |t: f64| {
        [
            origin[0] + t * dir[0],
            origin[1] + t * dir[1],
            origin[2] + t * dir[2],
        ]
    };
    // Signed height of the tip above the support.
    let above_support = |t: f64| {
        let p = at(t);
        p[2] - world.column_at(p[0], p[1]).support_m
    };
    let mut prev = 0.0;
    if above_support(0.0) <= 0.0 {
        return Contact::Nothing;
    }
    let mut t = SEARCH_STEP_M;
    while t <= max_travel_m + SEARCH_STEP_M {
        if above_support(t) <= 0.0 {
            let (mut lo, mut hi) = (prev, t);
            for _ in 0..30 {
                let mid = 0.5 * (lo + hi);
                if above_support(mid) <= 0.0 {
                    hi = mid
                } else {
                    lo = mid
                }
            }
            let p = at(hi);
            let c = world.column_at(p[0], p[1]);
            let below_surface_m = c.visible_m - c.support_m;
            if below_surface_m > spec.max_below_surface_m + DEPTH_TOLERANCE_M {
                // The tip gives up max_below_surface_m below the visible surface, on its line.
                let stop_z = c.visible_m - spec.max_below_surface_m;
                let t_stop = if dir[2] < 0.0 {
                    (origin[2] - stop_z) / -dir[2]
                } else {
                    hi
                };
                return Contact::Stopped {
                    point_m: at(t_stop.min(hi)),
                    inside: c.surface,
                };
            }
            return Contact::Support {
                point_m: p,
                stiffness_n_per_m: c.stiffness_n_per_m,
                through_canopy: c.surface == Surface::Plants,
            };
        }
        prev = t;
        t += SEARCH_STEP_M;
    }
    Contact::Nothing
}

/// The mean force of the hold phase, without noise.
pub fn hold_force_n(contact: &Contact, spec: &ProbeSpec) -> f64 {
    match *contact {
        Contact::Support {
            stiffness_n_per_m,
            through_canopy,
            ..
        } => {
            let drag = if through_canopy {
                spec.canopy_drag_n
            } else {
                0.0
            };
            (stiffness_n_per_m * spec.push_m + drag).min(spec.max_force_n)
        }
        Contact::Stopped {
            inside: Surface::Plants,
            ..
        } => spec.canopy_drag_n,
        Contact::Stopped { .. } | Contact::Nothing => 0.0,
    }
}

/// The whole force profile of one probe, `duration_s * sample_rate_hz` samples.
pub fn force_profile(contact: &Contact, spec: &ProbeSpec, rng: &mut Rng) -> Vec<f32> {
    let n = (spec.duration_s * spec.sample_rate_hz).round().max(1.0) as usize;
    let phase_n = n as f64 / 3.0;
    let (push_force, drag) = match *contact {
        Contact::Support {
            stiffness_n_per_m,
            through_canopy,
            ..
        } => (
            stiffness_n_per_m * spec.push_m,
            if through_canopy {
                spec.canopy_drag_n
            } else {
                0.0
            },
        ),
        Contact::Stopped {
            inside: Surface::Plants,
            ..
        } => (0.0, spec.canopy_drag_n),
        Contact::Stopped { .. } | Contact::Nothing => (0.0, 0.0),
    };
    (0..n)
        .map(|i| {
            let k = i as f64;
            // The tip reaches the canopy late in the approach, the support at the push's start.
            let clean = if k < phase_n {
                if k >= 0.7 * phase_n { drag } else { 0.0 }
            } else if k < 2.0 * phase_n {
                drag + push_force * ((k - phase_n + 1.0) / phase_n).min(1.0)
            } else {
                drag + push_force
            };
            let noisy = clean + spec.force_noise_n * rng.normal();
            noisy.clamp(0.0, spec.max_force_n) as f32
        })
        .collect()
}
