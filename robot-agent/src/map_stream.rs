//! What of the local map goes on the wire, map after map: a full map (a keyframe) every
//! `keyframe_every` maps, and in between only the window of cells that changed since they were
//! last sent (by more than half their layer's quantisation step, or from unknown to known);
//! inside the window, a cell of a layer that did not change (with its partner layers: a value
//! and its variance travel together) is sent as unknown, which the base station skips.
//!
//! The base station registers any window of a local map, so a window is an ordinary `LocalMap`:
//! the cells outside it are simply not measured again. The comparison is against the values as
//! last *sent*, not as last seen, so slow drift below the threshold per map is still sent once it
//! adds up. A keyframe resyncs a base station that lost maps (or restarted).

use hardware::Odometry;
use protocol::{LocalMap, MapLayer, Quantisation};
use terrain::grid_map::GridMap;
use terrain::{elevation, semantics, slope, step, traversability};

/// The local map's layers on the wire, each quantised as finely as its meaning needs and no
/// finer: the noise of what is measured sets the step (depth noise is >= 1 cm at 1 m, so 5 mm
/// steps lose nothing), and the bytes of a noisy layer grow with every bit kept below its noise.
pub const WIRE_LAYERS: [(&str, Quantisation); 11] = [
    (elevation::ELEVATION, Quantisation::Linear { step: 0.005 }),
    (
        elevation::ELEVATION_VARIANCE,
        Quantisation::Log { rel_error: 0.1 },
    ),
    (
        traversability::TRAVERSABILITY,
        Quantisation::Linear { step: 0.01 },
    ),
    (
        traversability::TRAVERSABILITY_VARIANCE,
        Quantisation::Log { rel_error: 0.1 },
    ),
    (
        traversability::TRAVERSABILITY_SOURCE,
        Quantisation::Linear { step: 1.0 },
    ),
    (
        traversability::COLLAPSIBILITY,
        Quantisation::Linear { step: 0.01 },
    ),
    (semantics::PLANTS, Quantisation::Linear { step: 0.01 }),
    (semantics::WATER, Quantisation::Linear { step: 0.01 }),
    (slope::SLOPE, Quantisation::Linear { step: 0.01 }),
    (slope::ROUGHNESS, Quantisation::Linear { step: 0.002 }),
    // The height step (what traversability takes as impassable beyond `critical_step_m`), for
    // the operator: its effect travels in traversability already.
    (step::STEP, Quantisation::Linear { step: 0.005 }),
];

/// Layers that travel together: a value and its variance (the base station fuses the value with
/// the variance beside it), and traversability with its source. Indexed like [`WIRE_LAYERS`].
const GROUP: [usize; 11] = [0, 0, 1, 1, 1, 2, 3, 4, 5, 6, 7];
const GROUPS: usize = 8;

/// The layers as last sent, on the world lattice.
struct Sent {
    origin_cell: [i64; 2],
    width: usize,
    height: usize,
    /// Per entry of [`WIRE_LAYERS`] the map has, row-major.
    layers: Vec<(usize, Vec<f32>)>,
}

/// Whether `new` differs from what was sent enough to matter at the layer's precision.
#[inline]
fn differs(q: Quantisation, sent: Option<f32>, new: f32) -> bool {
    let Some(old) = sent else {
        return !new.is_nan();
    };
    match (old.is_nan(), new.is_nan()) {
        (true, true) => false,
        (true, false) | (false, true) => true,
        (false, false) => match q {
            Quantisation::Linear { step } => (new - old).abs() >= step / 2.0,
            Quantisation::Log { rel_error } => {
                let (a, b) = (f64::from(old.abs()), f64::from(new.abs()));
                let (lo, hi) = (a.min(b), a.max(b));
                if lo == 0.0 {
                    hi > 0.0
                } else {
                    hi / lo >= 1.0 + f64::from(rel_error)
                }
            }
            // Raw, and kinds added later: any change.
            _ => new != old,
        },
    }
}

/// Chooses what of each local map to send.
pub struct MapStream {
    keyframe_every: u64,
    sent: Option<Sent>,
    since_keyframe: u64,
}

impl MapStream {
    /// `keyframe_every`: a full map every this many maps (1: always full).
    pub fn new(keyframe_every: u64) -> Self {
        Self {
            keyframe_every: keyframe_every.max(1),
            sent: None,
            since_keyframe: 0,
        }
    }

    /// Makes the next map a keyframe (the base station missed a map: a delta after the gap
    /// would leave its copy of the cells in between stale).
    pub fn resync(&mut self) {
        self.sent = None;
    }

    /// The next map message for `map`: a keyframe, or the window of what changed (at least the
    /// cell under the robot, so that there is always something to answer).
    pub fn next(&mut self, map: &GridMap, seq: u64, stamp_s: f64, odom: &Odometry) -> LocalMap {
        let g = *map.geometry();
        let (w, h) = (g.width, g.height);
        let layers: Vec<(usize, Vec<f32>)> = WIRE_LAYERS
            .iter()
            .enumerate()
            .filter_map(|(k, (name, _))| map.layer_id(name).map(|id| (k, map.to_row_major(id))))
            .collect();
        let keyframe = self.sent.is_none() || self.since_keyframe + 1 >= self.keyframe_every;
        // For each cell of this map, where the same world cell lies in what was sent.
        let sent = self
            .sent
            .as_ref()
            .filter(|s| s.layers.len() == layers.len());
        let offset = sent.map(|s| {
            (
                g.origin_cell[0] - s.origin_cell[0],
                g.origin_cell[1] - s.origin_cell[1],
            )
        });
        // Per group of layers, the cells that changed (every cell, for a keyframe).
        let mut changed_group = vec![vec![keyframe; w * h]; GROUPS];
        let (x0, y0, x1, y1) = if keyframe {
            (0, 0, w, h)
        } else {
            for (j, (k, values)) in layers.iter().enumerate() {
                let q = WIRE_LAYERS[*k].1;
                let group = &mut changed_group[GROUP[*k]];
                let old = sent.map(|s| (&s.layers[j].1, s.width, s.height));
                for y in 0..h {
                    let row = &values[y * w..(y + 1) * w];
                    let flags = &mut group[y * w..(y + 1) * w];
                    // The part of this row that was sent before: columns xa..xb, at sa in `old`.
                    let span = old.zip(offset).and_then(|((o, sw, sh), (dx, dy))| {
                        let sy = y as i64 + dy;
                        if sy < 0 || sy as usize >= sh {
                            return None;
                        }
                        let xa = (-dx).clamp(0, w as i64) as usize;
                        let xb = (sw as i64 - dx).clamp(0, w as i64) as usize;
                        let start = sy as usize * sw + (xa as i64 + dx).max(0) as usize;
                        (xa < xb).then(|| (xa, xb, &o[start..start + (xb - xa)]))
                    });
                    let (xa, xb) = span.map_or((0, 0), |(a, b, _)| (a, b));
                    for x in (0..xa).chain(xb..w) {
                        flags[x] = flags[x] || differs(q, None, row[x]);
                    }
                    if let Some((xa, xb, before)) = span {
                        for ((flag, &new), &was) in
                            flags[xa..xb].iter_mut().zip(&row[xa..xb]).zip(before)
                        {
                            *flag = *flag || differs(q, Some(was), new);
                        }
                    }
                }
            }
            let changed: Vec<bool> = (0..w * h)
                .map(|i| changed_group.iter().any(|g| g[i]))
                .collect();
            let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
            for y in 0..h {
                for x in 0..w {
                    if changed[y * w + x] {
                        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
                    }
                }
            }
            if x0 >= x1 {
                // Nothing changed: the cell under the robot.
                let c = g
                    .index_of(terrain::grid_map::Position::new(odom.x_m, odom.y_m))
                    .map_or((w / 2, h / 2), |c| (c.x, c.y));
                (c.0, c.1, c.0 + 1, c.1 + 1)
            } else {
                (x0, y0, x1, y1)
            }
        };
        // What the base station now holds: the window's new values, elsewhere what it held
        // (row spans copied, the map's shift applied once per row).
        let mut held = Vec::with_capacity(layers.len());
        for (j, (k, values)) in layers.iter().enumerate() {
            let mut v = if keyframe {
                values.clone()
            } else {
                let mut v = vec![f32::NAN; w * h];
                if let (Some(s), Some((dx, dy))) = (sent, offset) {
                    let old = &s.layers[j].1;
                    // Columns x with 0 <= x + dx < s.width.
                    let xa = (-dx).clamp(0, w as i64) as usize;
                    let xb = (s.width as i64 - dx).clamp(0, w as i64) as usize;
                    for y in 0..h {
                        let sy = y as i64 + dy;
                        if sy < 0 || sy as usize >= s.height || xa >= xb {
                            continue;
                        }
                        let row = sy as usize * s.width;
                        let (sa, sb) = ((xa as i64 + dx) as usize, (xb as i64 + dx) as usize);
                        v[y * w + xa..y * w + xb].copy_from_slice(&old[row + sa..row + sb]);
                    }
                }
                v
            };
            if !keyframe {
                let group = &changed_group[GROUP[*k]];
                for y in y0..y1 {
                    for x in x0..x1 {
                        let i = y * w + x;
                        if group[i] {
                            v[i] = values[i];
                        }
                    }
                }
            }
            held.push((*k, std::mem::take(&mut v)));
        }
        self.sent = Some(Sent {
            origin_cell: g.origin_cell,
            width: w,
            height: h,
            layers: held,
        });
        self.since_keyframe = if keyframe { 0 } else { self.since_keyframe + 1 };
        let (ww, wh) = (x1 - x0, y1 - y0);
        let origin = g.origin();
        LocalMap {
            seq,
            stamp_s,
            capture_pose: Some(protocol::CapturePose {
                x_m: odom.x_m,
                y_m: odom.y_m,
                z_m: odom.z_m,
                heading_rad: hardware::wrap_angle(odom.heading_rad),
            }),
            resolution_m: g.resolution_m,
            origin_x_m: origin.x + x0 as f64 * g.resolution_m,
            origin_y_m: origin.y + y0 as f64 * g.resolution_m,
            width: ww as u32,
            height: wh as u32,
            layers: layers
                .iter()
                .map(|(k, values)| {
                    let (name, quantisation) = WIRE_LAYERS[*k];
                    // Within the window, a cell whose group did not change is not measured
                    // again: unknown (NaN) on the wire, which the base station skips.
                    let group = &changed_group[GROUP[*k]];
                    let mut window = Vec::with_capacity(ww * wh);
                    for y in y0..y1 {
                        for x in x0..x1 {
                            let i = y * w + x;
                            window.push(if group[i] { values[i] } else { f32::NAN });
                        }
                    }
                    MapLayer {
                        name: name.to_owned(),
                        quantisation,
                        values: window,
                    }
                })
                .collect(),
        }
    }
}

/// The whole local map as one message (a keyframe).
pub fn wire_map(map: &GridMap, seq: u64, stamp_s: f64, odom: &Odometry) -> LocalMap {
    MapStream::new(1).next(map, seq, stamp_s, odom)
}

#[cfg(test)]
mod tests {
    use super::*;
    use terrain::grid_map::{Geometry, Index, Position};

    fn map() -> GridMap {
        let g = Geometry::new(0.05, 40, 30, Position::new(1.0, 2.0)).unwrap();
        let mut m = GridMap::new(g, &[elevation::ELEVATION, semantics::PLANTS]).unwrap();
        let e = m.layer_id(elevation::ELEVATION).unwrap();
        for y in 0..30 {
            for x in 0..40 {
                m.set(e, Index::new(x, y), 0.1);
            }
        }
        m
    }

    fn value(msg: &LocalMap, layer: &str, world: Position) -> Option<f32> {
        let l = msg.layers.iter().find(|l| l.name == layer)?;
        let x = ((world.x - msg.origin_x_m) / msg.resolution_m).floor() as i64;
        let y = ((world.y - msg.origin_y_m) / msg.resolution_m).floor() as i64;
        if x < 0 || y < 0 || x >= i64::from(msg.width) || y >= i64::from(msg.height) {
            return None;
        }
        Some(l.values[y as usize * msg.width as usize + x as usize])
    }

    /// The height step travels (for the console), and a step that changes alone is sent.
    #[test]
    fn the_height_step_goes_on_the_wire() {
        let odom = Odometry::default();
        let mut stream = MapStream::new(10);
        let mut m = map();
        let s = m.ensure_layer(step::STEP);
        for y in 0..30 {
            for x in 0..40 {
                m.set(s, Index::new(x, y), 0.0);
            }
        }
        let first = stream.next(&m, 1, 0.0, &odom);
        assert_eq!(
            value(&first, step::STEP, Position::new(1.52, 2.52)),
            Some(0.0)
        );
        m.set(s, Index::new(10, 10), 0.12);
        let delta = stream.next(&m, 2, 0.2, &odom);
        assert_eq!((delta.width, delta.height), (1, 1), "only the changed cell");
        assert_eq!(
            value(&delta, step::STEP, Position::new(1.52, 2.52)),
            Some(0.12)
        );
    }

    #[test]
    fn after_a_resync_the_next_map_is_whole() {
        let odom = Odometry::default();
        let mut stream = MapStream::new(10);
        let m = map();
        assert_eq!(stream.next(&m, 1, 0.0, &odom).width, 40);
        assert_eq!(stream.next(&m, 2, 0.2, &odom).width, 1, "a delta");
        stream.resync();
        let whole = stream.next(&m, 3, 0.4, &odom);
        assert_eq!((whole.width, whole.height), (40, 30), "whole after the gap");
        assert_eq!(stream.next(&m, 4, 0.6, &odom).width, 1, "deltas again");
    }

    #[test]
    fn only_the_changed_window_goes_between_keyframes() {
        let odom = Odometry::default();
        let mut stream = MapStream::new(3);
        let mut m = map();
        let first = stream.next(&m, 1, 0.0, &odom);
        assert_eq!(
            (first.width, first.height),
            (40, 30),
            "the first map is whole"
        );
        // Change a 3 x 2 block, and one cell by less than half a step (not sent).
        let e = m.layer_id(elevation::ELEVATION).unwrap();
        for (x, y) in [(10, 5), (12, 6)] {
            m.set(e, Index::new(x, y), 0.2);
        }
        m.set(e, Index::new(30, 20), 0.102);
        let second = stream.next(&m, 2, 0.2, &odom);
        assert_eq!((second.width, second.height), (3, 2));
        let p = m.geometry().position_of(Index::new(12, 6));
        assert_eq!(value(&second, elevation::ELEVATION, p), Some(0.2));
        // Inside the window, an unchanged cell is not measured again.
        let q = m.geometry().position_of(Index::new(11, 5));
        assert!(value(&second, elevation::ELEVATION, q).is_some_and(f32::is_nan));
        // Drift adds up against what was sent: 0.102 then 0.104 is 4 mm off the 0.1 sent.
        m.set(e, Index::new(30, 20), 0.104);
        let third = stream.next(&m, 3, 0.4, &odom);
        assert_eq!((third.width, third.height), (1, 1));
        let p = m.geometry().position_of(Index::new(30, 20));
        assert_eq!(value(&third, elevation::ELEVATION, p), Some(0.104));
        let fourth = stream.next(&m, 4, 0.6, &odom);
        assert_eq!(
            (fourth.width, fourth.height),
            (40, 30),
            "every third map is whole"
        );
        let fifth = stream.next(&m, 5, 0.8, &odom);
        assert_eq!(
            (fifth.width, fifth.height),
            (1, 1),
            "nothing changed: one cell"
        );
    }

    #[test]
    fn cells_that_come_into_the_map_as_it_moves_are_sent() {
        let odom = Odometry::default();
        let mut stream = MapStream::new(100);
        let mut m = map();
        stream.next(&m, 1, 0.0, &odom);
        // Move the map 0.5 m east: a strip of new (unknown) cells, then measured.
        m.move_to(Position::new(2.5, 2.75));
        let e = m.layer_id(elevation::ELEVATION).unwrap();
        let g = *m.geometry();
        let mut fresh = 0;
        for y in 0..g.height {
            for x in 0..g.width {
                if m.get(e, Index::new(x, y)).is_some_and(f32::is_nan) {
                    m.set(e, Index::new(x, y), 0.3);
                    fresh += 1;
                }
            }
        }
        assert!(fresh > 0);
        let msg = stream.next(&m, 2, 0.2, &odom);
        assert_eq!(msg.height, 30);
        assert_eq!(msg.width as usize * 30, fresh, "exactly the new strip");
    }
}
