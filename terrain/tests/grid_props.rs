//! Property tests of the grid map's geometry: index <-> position round trips and `move_to`.
#![allow(clippy::unwrap_used)] // A test: a failed unwrap is a failed test.

use proptest::prelude::*;
use terrain::grid_map::{Geometry, GridMap, Index, Position};

fn geometry() -> impl Strategy<Value = Geometry> {
    (
        prop::sample::select(vec![0.02, 0.05, 0.1, 0.25, 1.0]),
        1usize..200,
        1usize..200,
        -1000.0f64..1000.0,
        -1000.0f64..1000.0,
    )
        .prop_map(|(r, w, h, x, y)| Geometry::new(r, w, h, Position::new(x, y)).unwrap())
}

proptest! {
    /// Every index maps to its cell centre and back.
    #[test]
    fn index_position_index(g in geometry(), fx in 0.0f64..1.0, fy in 0.0f64..1.0) {
        let i = Index::new(
            ((fx * g.width as f64) as usize).min(g.width - 1),
            ((fy * g.height as f64) as usize).min(g.height - 1),
        );
        prop_assert_eq!(g.index_of(g.position_of(i)), Some(i));
    }

    /// Every position inside the map lies in the cell it maps to, within half a cell of its
    /// centre; every position outside maps to nothing.
    #[test]
    fn position_index_position(g in geometry(), fx in -0.5f64..1.5, fy in -0.5f64..1.5) {
        let (w_m, h_m) = g.extent_m();
        let o = g.origin();
        let p = Position::new(o.x + fx * w_m, o.y + fy * h_m);
        // Away from the border by more than rounding can move a point.
        let margin = 1e-9;
        let inside = (margin..1.0 - margin).contains(&fx) && (margin..1.0 - margin).contains(&fy);
        let outside = !(-margin..1.0 + margin).contains(&fx) || !(-margin..1.0 + margin).contains(&fy);
        match g.index_of(p) {
            Some(i) => {
                prop_assert!(!outside, "a position outside the map has no index");
                let c = g.position_of(i);
                let half = g.resolution_m / 2.0 + 1e-9 * (1.0 + p.x.abs().max(p.y.abs()));
                prop_assert!((c.x - p.x).abs() <= half && (c.y - p.y).abs() <= half);
                prop_assert!(g.is_inside(p));
            }
            None => prop_assert!(!inside, "a position inside the map must have an index"),
        }
    }

    /// After any sequence of moves, each cell holds the value of the world cell it covers, or
    /// NaN if that cell entered the window since it was written.
    #[test]
    fn move_to_keeps_world_cells(moves in prop::collection::vec((-3.0f64..3.0, -3.0f64..3.0), 1..12)) {
        let g = Geometry::centered(0.1, 2.0, 1.5, Position::new(0.0, 0.0)).unwrap();
        let mut map = GridMap::new(g, &["v"]).unwrap();
        let id = map.layer_id("v").unwrap();
        let value = |c: [i64; 2]| (c[0] * 10_000 + c[1]) as f32;
        let mut centre = Position::new(0.0, 0.0);
        for (dx, dy) in moves {
            // Fill the unknown cells with their world value, then move.
            let g = *map.geometry();
            for y in 0..g.height {
                for x in 0..g.width {
                    let i = Index::new(x, y);
                    if map.get(id, i).unwrap().is_nan() {
                        map.set(id, i, value([g.origin_cell[0] + x as i64, g.origin_cell[1] + y as i64]));
                    }
                }
            }
            let before = map.clone();
            centre = Position::new(centre.x + dx, centre.y + dy);
            map.move_to(centre);
            let g = *map.geometry();
            for y in 0..g.height {
                for x in 0..g.width {
                    let cell = [g.origin_cell[0] + x as i64, g.origin_cell[1] + y as i64];
                    let v = map.get(id, Index::new(x, y)).unwrap();
                    if before.geometry().index_of_lattice(cell).is_some() {
                        prop_assert_eq!(v, value(cell));
                    } else {
                        prop_assert!(v.is_nan());
                    }
                }
            }
        }
    }
}
