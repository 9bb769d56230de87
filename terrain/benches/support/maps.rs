//! The planner benchmarks' maps, 1000 x 1000 cells at 0.05 m: a seeded smooth traversability
//! field (flat ground with rough patches), an unexplored (NaN) area, impassable blobs of 0.5 to
//! 2 m, and two walls (see `Walls`) that force a detour. Shared by `benches/planner.rs` and a
//! measurement in `src/planner/tests.rs` (included there by path).

pub const SIDE: usize = 1000;
pub const RESOLUTION_M: f64 = 0.05;

/// SplitMix64: a seeded generator, so that every run benchmarks the same map.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Value noise in [0, 1]: random values on a lattice of `spacing` cells, smoothly interpolated.
fn value_noise(rng: &mut Rng, spacing: usize) -> Vec<f64> {
    let lattice = SIDE / spacing + 2;
    let knots: Vec<f64> = (0..lattice * lattice).map(|_| rng.unit()).collect();
    let smooth = |t: f64| t * t * (3.0 - 2.0 * t);
    let mut field = Vec::with_capacity(SIDE * SIDE);
    for y in 0..SIDE {
        for x in 0..SIDE {
            let (gx, gy) = (x / spacing, y / spacing);
            let tx = smooth((x % spacing) as f64 / spacing as f64);
            let ty = smooth((y % spacing) as f64 / spacing as f64);
            let knot = |i: usize, j: usize| knots[(gy + j) * lattice + gx + i];
            let bottom = knot(0, 0) + (knot(1, 0) - knot(0, 0)) * tx;
            let top = knot(0, 1) + (knot(1, 1) - knot(0, 1)) * tx;
            field.push(bottom + (top - bottom) * ty);
        }
    }
    field
}

/// The obstacles that force the path off the straight line.
#[derive(Clone, Copy, Debug)]
pub enum Walls {
    /// Two walls of 30 m that the diagonal crosses: a detour around the end of each.
    Detour,
    /// Two walls of 40 m from opposite sides: an S-shaped path almost three times the straight
    /// line. The worst case for A*, whose octile heuristic then says little.
    Maze,
}

pub fn make_map(walls: Walls) -> Vec<f32> {
    let mut rng = Rng(0x7e77_a9b0);
    let coarse = value_noise(&mut rng, 80);
    let fine = value_noise(&mut rng, 16);
    // Flat ground (T = 1) where the noise is low, rough patches down to T = 0.1 where it is high.
    let mut values: Vec<f32> = coarse
        .iter()
        .zip(&fine)
        .map(|(c, f)| (1.3 - 1.2 * (0.7 * c + 0.3 * f)).clamp(0.1, 1.0) as f32)
        .collect();
    let mut set = |x: usize, y: usize, value: f32| values[y * SIDE + x] = value;

    // An unexplored area.
    for y in 50..300 {
        for x in 700..950 {
            set(x, y, f32::NAN);
        }
    }
    // Walls 0.3 m thick.
    let (first, second) = match walls {
        Walls::Detour => ((300..306, 0..600), (450..SIDE, 650..656)),
        Walls::Maze => ((300..306, 0..800), (650..656, 200..SIDE)),
    };
    for (xs, ys) in [first, second] {
        for y in ys {
            for x in xs.clone() {
                set(x, y, 0.0);
            }
        }
    }
    // Impassable blobs of 0.5 to 2 m radius, none within 3 m of the start or the goal.
    let mut blobs = 0;
    while blobs < 80 {
        let (cx, cy) = (rng.unit() * SIDE as f64, rng.unit() * SIDE as f64);
        let radius = 10.0 + rng.unit() * 30.0;
        let near_corner = |x: f64, y: f64| (cx - x).hypot(cy - y) < radius + 60.0;
        if near_corner(10.0, 10.0) || near_corner(989.0, 989.0) {
            continue;
        }
        blobs += 1;
        let (x0, x1) = (
            (cx - radius).max(0.0) as usize,
            ((cx + radius) as usize).min(SIDE - 1),
        );
        let (y0, y1) = (
            (cy - radius).max(0.0) as usize,
            ((cy + radius) as usize).min(SIDE - 1),
        );
        for y in y0..=y1 {
            for x in x0..=x1 {
                if (x as f64 - cx).hypot(y as f64 - cy) <= radius {
                    set(x, y, 0.0);
                }
            }
        }
    }
    values
}
