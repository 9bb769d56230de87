//! Unit tests of the planner, mostly on small maps drawn as ASCII pictures.
//!
//! Picture legend: `.` is `T = 1`, `#` is `T = 0`, `?` unknown, a digit `n` is `T = n / 10`,
//! `S` and `G` are the start and goal (`T = 1`). The top line is the highest `y`. In expected
//! pictures, `*` marks the path's cells between `S` and `G`.

use std::f64::consts::SQRT_2;

use super::prepared::{self, squared_distance_transform};
use super::*;
use crate::grid_map::CellRect;

/// A map parsed from a picture, with its start and goal if drawn.
struct Map {
    width: usize,
    height: usize,
    values: Vec<f32>,
    start: Option<Index>,
    goal: Option<Index>,
}

impl Map {
    fn parse(picture: &str) -> Self {
        let rows: Vec<&str> = picture
            .lines()
            .map(str::trim)
            .filter(|line| !line.is_empty())
            .collect();
        let height = rows.len();
        let width = rows[0].len();
        let mut map = Map {
            width,
            height,
            values: vec![0.0; width * height],
            start: None,
            goal: None,
        };
        for (row, line) in rows.iter().enumerate() {
            assert_eq!(line.len(), width, "ragged picture");
            let y = height - 1 - row;
            for (x, c) in line.chars().enumerate() {
                map.values[y * width + x] = match c {
                    '.' => 1.0,
                    '#' => 0.0,
                    '?' => f32::NAN,
                    'S' => {
                        map.start = Some(Index::new(x, y));
                        1.0
                    }
                    'G' => {
                        map.goal = Some(Index::new(x, y));
                        1.0
                    }
                    digit => digit.to_digit(10).expect("unknown picture character") as f32 / 10.0,
                };
            }
        }
        map
    }

    fn grid(&self, resolution_m: f64) -> TraversabilityGrid<'_> {
        TraversabilityGrid {
            width: self.width,
            height: self.height,
            resolution_m,
            values: &self.values,
        }
    }

    fn prepare(&self, resolution_m: f64, config: &PlannerConfig) -> PreparedGrid {
        PreparedGrid::new(&self.grid(resolution_m), config).unwrap()
    }

    fn plan(&self, resolution_m: f64, config: &PlannerConfig) -> Result<Path, PlanError> {
        let prepared = self.prepare(resolution_m, config);
        let (start, goal) = (self.start.unwrap(), self.goal.unwrap());
        let dijkstra = Planner::new().plan_with(&prepared, start, goal, Algorithm::Dijkstra);
        let a_star = Planner::new().plan_with(&prepared, start, goal, Algorithm::AStar);
        match (&dijkstra, &a_star) {
            (Ok(d), Ok(a)) => assert_close(d.cost, a.cost),
            _ => assert_eq!(dijkstra, a_star),
        }
        dijkstra
    }

    /// The map redrawn with the path's cells as `*`.
    fn draw(&self, path: &Path) -> String {
        let mut lines = Vec::new();
        for y in (0..self.height).rev() {
            let line: String = (0..self.width)
                .map(|x| {
                    let cell = Index::new(x, y);
                    let value = self.values[y * self.width + x];
                    if Some(cell) == self.start {
                        'S'
                    } else if Some(cell) == self.goal {
                        'G'
                    } else if path.cells.contains(&cell) {
                        '*'
                    } else if value.is_nan() {
                        '?'
                    } else if value == 1.0 {
                        '.'
                    } else if value == 0.0 {
                        '#'
                    } else {
                        char::from_digit((value * 10.0).round() as u32, 10).unwrap()
                    }
                })
                .collect();
            lines.push(line);
        }
        lines.join("\n")
    }
}

fn trim_picture(picture: &str) -> String {
    let lines: Vec<&str> = picture
        .lines()
        .map(str::trim)
        .filter(|line| !line.is_empty())
        .collect();
    lines.join("\n")
}

fn assert_close(actual: f64, expected: f64) {
    assert!(
        (actual - expected).abs() <= 1e-6 * expected.abs().max(1.0),
        "{actual} != {expected}"
    );
}

fn no_inflation() -> PlannerConfig {
    PlannerConfig {
        inflation_radius_m: 0.0,
        ..PlannerConfig::default()
    }
}

/// Plans twice from `start` to `goal` with `memory`: the second plan on a grid builds it.
fn build_memory(
    planner: &mut Planner,
    grid: &PreparedGrid,
    start: Index,
    goal: Index,
    memory: &mut GoalMemory,
) {
    for _ in 0..2 {
        planner
            .plan_remembering(grid, start, goal, memory)
            .expect("a path");
    }
}

/// Plans on `picture` (1 m cells) and compares the drawn path and its cost.
fn check(picture: &str, config: &PlannerConfig, expected_picture: &str, expected_cost: f64) {
    let map = Map::parse(picture);
    let path = map.plan(1.0, config).unwrap();
    assert_eq!(map.draw(&path), trim_picture(expected_picture));
    assert_close(path.cost, expected_cost);
}

#[test]
fn straight_line_on_a_uniform_grid() {
    // Four 0.1 m moves on T = 1: cost = length = 0.4.
    let map = Map::parse("S...G");
    let path = map.plan(0.1, &no_inflation()).unwrap();
    assert_eq!(path.cells.len(), 5);
    assert_close(path.cost, 0.4);
    assert_close(path.length_m, 0.4);

    // On T = 0.5 each move costs 0.1 * (1 + 3 * 0.5) = 0.25.
    let map = Map::parse("55555");
    let prepared = map.prepare(0.1, &no_inflation());
    let path = Planner::new()
        .plan(&prepared, Index::new(0, 0), Index::new(4, 0))
        .unwrap();
    assert_close(path.cost, 1.0);
    assert_close(path.length_m, 0.4);

    // Corner to corner of a 5 x 5 grid: four diagonal moves.
    let map = Map::parse("....G\n.....\n.....\n.....\nS....");
    let path = map.plan(0.1, &no_inflation()).unwrap();
    assert_eq!(path.cells.len(), 5);
    assert_close(path.cost, 0.4 * SQRT_2);
}

#[test]
fn goes_around_a_high_cost_region() {
    // Straight on: 1 + 3.7 + 1 + 1 = 6.7. Around the top of the T = 0.1 cells: 4 * sqrt(2).
    check(
        "
        .....
        .....
        .....
        ..1..
        S.1.G
        ",
        &no_inflation(),
        "
        .....
        .....
        ..*..
        .*1*.
        S.1.G
        ",
        4.0 * SQRT_2,
    );
}

#[test]
fn goes_through_a_high_cost_region_when_going_around_is_dearer() {
    // Straight on: 1 + 3.7 + 1 + 1 = 6.7. Around through (2, 4): 2 * (2 * sqrt(2) + 2) = 9.66.
    check(
        "
        .....
        ..1..
        ..1..
        ..1..
        S.1.G
        ",
        &no_inflation(),
        "
        .....
        ..1..
        ..1..
        ..1..
        S***G
        ",
        6.7,
    );
}

#[test]
fn a_wall_makes_the_goal_unreachable() {
    let map = Map::parse(
        "
        ..#..
        ..#..
        S.#.G
        ",
    );
    let error = map.plan(1.0, &no_inflation()).unwrap_err();
    assert_eq!(
        error,
        PlanError::Unreachable {
            start: Index::new(0, 0),
            goal: Index::new(4, 0),
        }
    );
    assert!(
        error
            .to_string()
            .starts_with("no traversable path from start cell (0, 0)")
    );
}

#[test]
fn no_corner_cutting_past_an_impassable_cell() {
    // Around the corner: 2 moves of 1 m, not one of sqrt(2).
    check(".G\nS#", &no_inflation(), "*G\nS#", 2.0);
    let map = Map::parse("#G\nS#");
    assert!(matches!(
        map.plan(1.0, &no_inflation()),
        Err(PlanError::Unreachable { .. })
    ));
}

/// Brute force: the distance in metres from `cell` to the nearest impassable cell of `map`.
fn distance_to_impassable_m(map: &Map, cell: Index, resolution_m: f64) -> f64 {
    let mut best = f64::INFINITY;
    for y in 0..map.height {
        for x in 0..map.width {
            if map.values[y * map.width + x] <= 0.05 {
                let dx = x as f64 - cell.x as f64;
                let dy = y as f64 - cell.y as f64;
                best = best.min(dx.hypot(dy) * resolution_m);
            }
        }
    }
    best
}

#[test]
fn inflation_keeps_the_footprint_off_impassable_cells() {
    let map = Map::parse(
        "
        ...........#.........
        ...........#.........
        ....##..........##...
        ....##..........##...
        ................##...
        S..........#........G
        ...........#.........
        ...#.......#.........
        ...........#.........
        ",
    );
    let resolution_m = 0.1;
    for radius_m in [0.0, 0.05, 0.1, 0.15] {
        let config = PlannerConfig {
            inflation_radius_m: radius_m,
            ..PlannerConfig::default()
        };
        let path = map.plan(resolution_m, &config).unwrap();
        for &cell in &path.cells {
            let clearance_m = distance_to_impassable_m(&map, cell, resolution_m);
            assert!(
                clearance_m > radius_m,
                "radius {radius_m}: {cell:?} at {clearance_m} m"
            );
        }
    }

    // The gap at x = 11 is 3 cells high: its middle cell is 0.2 m from the wall on either side,
    // the others 0.1 m, so a 0.15 m footprint fits through the middle only.
    let fits = PlannerConfig {
        inflation_radius_m: 0.15,
        ..PlannerConfig::default()
    };
    let path = map.plan(resolution_m, &fits).unwrap();
    assert!(path.cells.contains(&Index::new(11, 5)));
    let too_wide = PlannerConfig {
        inflation_radius_m: 0.2,
        ..PlannerConfig::default()
    };
    assert!(matches!(
        map.plan(resolution_m, &too_wide),
        Err(PlanError::Unreachable { .. })
    ));
}

#[test]
fn a_start_inside_the_inflated_zone_backs_away_from_the_obstacle() {
    let map = Map::parse(
        "
        ..........
        ..........
        .#S......G
        ..........
        ..........
        ",
    );
    let resolution_m = 0.1;
    let config = PlannerConfig {
        inflation_radius_m: 0.25,
        ..PlannerConfig::default()
    };
    let prepared = map.prepare(resolution_m, &config);
    assert_eq!(
        prepared.class(map.start.unwrap()),
        Some(CellClass::Inflated)
    );
    let path = map.plan(resolution_m, &config).unwrap();
    let clearances: Vec<f64> = path
        .cells
        .iter()
        .map(|&cell| prepared.clearance_m(cell).unwrap())
        .collect();
    let inside = clearances.iter().take_while(|&&c| c <= 0.25).count();
    assert!(
        inside >= 2,
        "the start and at least one more cell are inflated"
    );
    assert!(
        clearances[..inside]
            .windows(2)
            .all(|pair| pair[0] < pair[1])
    );
    assert!(clearances[inside..].iter().all(|&c| c > 0.25));
}

#[test]
fn a_start_in_a_passage_narrower_than_the_footprint_walks_out_along_its_middle() {
    // A passage 0.5 m wide between two walls and an inflation of 0.3 m: every cell of it is
    // inflated, its middle row (0.3 m from both walls) no less than the others. The robot stands
    // in the middle, far from both ends; the way out is along the middle row, where the distance
    // to the walls stays the same, to the passage's open end.
    let map = Map::parse(
        "
        ..............................
        ##########################....
        ..............................
        ..............................
        ............S.................
        ..............................
        ..............................
        ##########################....
        .............................G
        ",
    );
    let resolution_m = 0.1;
    let config = PlannerConfig {
        inflation_radius_m: 0.3,
        ..PlannerConfig::default()
    };
    let prepared = map.prepare(resolution_m, &config);
    let start = map.start.unwrap();
    assert_eq!(prepared.class(start), Some(CellClass::Inflated));
    for algorithm in [Algorithm::Dijkstra, Algorithm::AStar] {
        let path = Planner::new()
            .plan_with(&prepared, start, map.goal.unwrap(), algorithm)
            .unwrap();
        let clearances: Vec<f64> = path
            .cells
            .iter()
            .map(|&cell| prepared.clearance_m(cell).unwrap())
            .collect();
        // Never closer to a wall than at the start, and out of the inflated zone for good once
        // out of it.
        let inflated = |cell: &Index| prepared.class(*cell) == Some(CellClass::Inflated);
        let inside = path.cells.iter().take_while(|&cell| inflated(cell)).count();
        assert!(inside > 10, "{algorithm:?}: {:?}", path.cells);
        assert!(
            clearances[..inside]
                .windows(2)
                .all(|pair| pair[0] <= pair[1]),
            "{algorithm:?}: {clearances:?}"
        );
        assert!(!path.cells[inside..].iter().any(inflated));
    }
    // (That a path from a free start never enters the inflated zone, equal distances or not, is
    // `inflation_keeps_the_footprint_off_impassable_cells`.)
}

#[test]
fn unknown_cells_are_costed_at_unknown_score() {
    let map = Map::parse("S???G");
    // Three unknown cells and the goal: 3 * (1 + 3 * 0.1) + 1 = 4.9.
    let path = map.plan(1.0, &no_inflation()).unwrap();
    assert_close(path.cost, 4.9);
    let pessimist = PlannerConfig {
        unknown_score: 0.5,
        ..no_inflation()
    };
    assert_close(map.plan(1.0, &pessimist).unwrap().cost, 3.0 * 2.5 + 1.0);

    // A score at or below the threshold makes unknown cells impassable.
    let cautious = PlannerConfig {
        unknown_score: 0.05,
        ..no_inflation()
    };
    assert!(matches!(
        map.plan(1.0, &cautious),
        Err(PlanError::Unreachable { .. })
    ));

    // Unknown ground (factor 1.3) is preferred to known T = 0.5 ground (factor 2.5).
    check(
        "
        ?????
        S555G
        ",
        &no_inflation(),
        "
        ?***?
        S555G
        ",
        // Up a diagonal into unknown ground, two unknown cells, down a diagonal into the goal.
        1.3 * SQRT_2 + 2.0 * 1.3 + SQRT_2,
    );
}

#[test]
fn start_and_goal_checks() {
    let map = Map::parse(
        "
        ......
        .#....
        ......
        ",
    );
    let config = PlannerConfig {
        inflation_radius_m: 1.0,
        ..PlannerConfig::default()
    };
    let prepared = map.prepare(1.0, &config);
    let mut planner = Planner::new();
    let mut plan = |start: (usize, usize), goal: (usize, usize)| {
        planner.plan(
            &prepared,
            Index::new(start.0, start.1),
            Index::new(goal.0, goal.1),
        )
    };
    let cases = [
        (
            plan((6, 0), (0, 0)),
            "start cell (6, 0) is outside the 6 x 3 cell map",
        ),
        (
            plan((5, 0), (0, 3)),
            "goal cell (0, 3) is outside the 6 x 3 cell map",
        ),
        (
            plan((1, 1), (5, 0)),
            "start cell (1, 1) is impassable terrain, so no path can leave it",
        ),
        (
            plan((5, 0), (1, 1)),
            "goal cell (1, 1) is impassable terrain",
        ),
        (
            plan((5, 0), (2, 1)),
            "goal cell (2, 1) is too close to impassable terrain for the robot's footprint; \
             pick a goal farther from obstacles",
        ),
    ];
    for (result, message) in cases {
        assert_eq!(result.unwrap_err().to_string(), message);
    }
    assert_eq!(
        plan((6, 0), (0, 0)).unwrap_err(),
        PlanError::StartOutside {
            start: Index::new(6, 0),
            width: 6,
            height: 3,
        }
    );
    assert_eq!(
        plan((5, 0), (2, 1)).unwrap_err(),
        PlanError::GoalBlocked {
            goal: Index::new(2, 1),
            reason: Blocked::WithinFootprint,
        }
    );
    // The start may be inside the inflated zone.
    assert!(plan((2, 1), (5, 0)).is_ok());

    let same = plan((4, 2), (4, 2)).unwrap();
    assert_eq!(same.cells, vec![Index::new(4, 2)]);
    assert_eq!((same.cost, same.length_m, same.expanded), (0.0, 0.0, 0));
}

/// A seeded xorshift generator, so that the random maps are the same on every run.
struct Rng(u64);

impl Rng {
    fn next_f32(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn random_values(rng: &mut Rng, cells: usize) -> Vec<f32> {
    (0..cells)
        .map(|_| match rng.next_f32() {
            r if r < 0.03 => 0.0,
            r if r < 0.1 => f32::NAN,
            _ => 0.06 + 0.94 * rng.next_f32(),
        })
        .collect()
}

#[test]
fn dijkstra_and_a_star_find_the_same_cost() {
    let (width, height) = (80, 60);
    let mut rng = Rng(0x5eed);
    let values = random_values(&mut rng, width * height);
    let grid = TraversabilityGrid {
        width,
        height,
        resolution_m: 0.05,
        values: &values,
    };
    let config = PlannerConfig {
        inflation_radius_m: 0.06,
        ..PlannerConfig::default()
    };
    let prepared = PreparedGrid::new(&grid, &config).unwrap();
    let mut planner = Planner::new();
    let mut found = 0;
    for _ in 0..200 {
        let mut cell = || {
            Index::new(
                (rng.next_f32() * width as f32) as usize,
                (rng.next_f32() * height as f32) as usize,
            )
        };
        let (start, goal) = (cell(), cell());
        let dijkstra = planner.plan_with(&prepared, start, goal, Algorithm::Dijkstra);
        let a_star = planner.plan_with(&prepared, start, goal, Algorithm::AStar);
        match (dijkstra, a_star) {
            (Ok(d), Ok(a)) => {
                found += 1;
                assert!(
                    (d.cost - a.cost).abs() <= 1e-9 * d.cost,
                    "{} vs {}",
                    d.cost,
                    a.cost
                );
                assert!(a.expanded <= d.expanded);
            }
            (d, a) => assert_eq!(d, a),
        }
    }
    assert!(found > 50, "only {found} plans found a path");
}

#[test]
fn a_planner_is_reusable_across_grids_of_any_size() {
    let mut rng = Rng(7);
    let big = random_values(&mut rng, 50 * 40);
    let small = random_values(&mut rng, 9 * 7);
    let prepare = |width, height, values: &[f32]| {
        let grid = TraversabilityGrid {
            width,
            height,
            resolution_m: 1.0,
            values,
        };
        PreparedGrid::new(&grid, &no_inflation()).unwrap()
    };
    let (big, small) = (prepare(50, 40, &big), prepare(9, 7, &small));
    let mut reused = Planner::with_capacity(10);
    for (grid, goal) in [
        (&big, Index::new(45, 35)),
        (&small, Index::new(8, 6)),
        (&big, Index::new(30, 2)),
    ] {
        for start in [Index::new(0, 0), Index::new(3, 4)] {
            let fresh = Planner::new().plan(grid, start, goal);
            assert_eq!(reused.plan(grid, start, goal), fresh);
        }
    }
}

#[test]
fn waypoints_are_cell_centres() {
    let path = Path {
        cells: vec![Index::new(0, 0), Index::new(1, 2)],
        cost: 0.0,
        length_m: 0.0,
        expanded: 0,
        resolution_m: 0.5,
    };
    let waypoints = path.waypoints(Position::new(10.0, -20.0));
    assert_eq!(
        waypoints,
        vec![Position::new(10.25, -19.75), Position::new(10.75, -18.75)]
    );
}

#[test]
fn the_distance_transform_is_exact() {
    let (width, height) = (37, 23);
    let mut rng = Rng(99);
    for density in [0.0, 0.002, 0.05, 0.5] {
        let obstacle: Vec<bool> = (0..width * height)
            .map(|_| rng.next_f32() < density)
            .collect();
        let field = squared_distance_transform(width, height, &obstacle);
        for y in 0..height {
            for x in 0..width {
                let mut best = u32::MAX;
                for oy in 0..height {
                    for ox in 0..width {
                        if obstacle[oy * width + ox] {
                            let d = x.abs_diff(ox).pow(2) + y.abs_diff(oy).pow(2);
                            best = best.min(d as u32);
                        }
                    }
                }
                assert_eq!(
                    field[y * width + x],
                    best,
                    "({x}, {y}) at density {density}"
                );
            }
        }
    }
}

#[test]
fn the_inflation_radius_boundary_is_inclusive() {
    // 0.35 m at 0.05 m is 7 cells, although 0.35 / 0.05 is 6.999999999999999 in binary.
    let mut values = vec![1.0; 20];
    values[0] = 0.0;
    let grid = TraversabilityGrid {
        width: 20,
        height: 1,
        resolution_m: 0.05,
        values: &values,
    };
    let config = PlannerConfig {
        inflation_radius_m: 0.35,
        ..PlannerConfig::default()
    };
    let prepared = PreparedGrid::new(&grid, &config).unwrap();
    assert_eq!(prepared.class(Index::new(7, 0)), Some(CellClass::Inflated));
    assert_eq!(prepared.class(Index::new(8, 0)), Some(CellClass::Free));
}

#[test]
fn config_reads_from_toml_with_defaults() {
    let config: PlannerConfig = toml::from_str("").unwrap();
    assert_eq!(config, PlannerConfig::default());
    let config: PlannerConfig =
        toml::from_str("algorithm = \"a_star\"\ninflation_radius_m = 0.5").unwrap();
    assert_eq!(config.algorithm, Algorithm::AStar);
    assert_eq!(config.inflation_radius_m, 0.5);
    assert_eq!(config.cost_weight_k, 3.0);
    let text = toml::to_string(&config).unwrap();
    assert_eq!(toml::from_str::<PlannerConfig>(&text).unwrap(), config);
}

#[test]
fn bad_grids_and_configs_are_rejected() {
    let values = [1.0; 6];
    let grid = |width, height, resolution_m| TraversabilityGrid {
        width,
        height,
        resolution_m,
        values: &values,
    };
    let config = PlannerConfig::default();
    let error = |grid, config| PreparedGrid::new(&grid, &config).unwrap_err().to_string();
    assert_eq!(
        error(grid(4, 2, 1.0), config),
        "traversability grid is 4 x 2 cells, so it needs 8 values, but it has 6"
    );
    assert_eq!(
        error(grid(0, 2, 1.0), config),
        "traversability grid is empty (0 x 2 cells)"
    );
    assert_eq!(
        error(grid(3, 2, 0.0), config),
        "grid resolution must be a finite number of metres > 0, got 0"
    );
    let negative_k = PlannerConfig {
        cost_weight_k: -1.0,
        ..config
    };
    assert_eq!(
        error(grid(3, 2, 1.0), negative_k),
        "planner config: cost_weight_k = -1 is invalid (expected a finite number >= 0)"
    );
    let nan_radius = PlannerConfig {
        inflation_radius_m: f64::NAN,
        ..config
    };
    assert!(matches!(
        PreparedGrid::new(&grid(3, 2, 1.0), &nan_radius),
        Err(PrepareError::InvalidConfig {
            field: "inflation_radius_m",
            ..
        })
    ));
    let unknown = PlannerConfig {
        unknown_score: 1.5,
        ..config
    };
    assert!(PreparedGrid::new(&grid(3, 2, 1.0), &unknown).is_err());
}

/// A grid of 5 cm cells prepared with `config`.
fn prepared_5cm(
    width: usize,
    height: usize,
    values: &[f32],
    config: &PlannerConfig,
) -> PreparedGrid {
    let grid = TraversabilityGrid {
        width,
        height,
        resolution_m: 0.05,
        values,
    };
    PreparedGrid::new(&grid, config).unwrap()
}

/// A random rectangle inside a `width` x `height` grid.
fn random_rect(rng: &mut Rng, width: usize, height: usize, max_side: usize) -> CellRect {
    let w = 1 + (rng.next_f32() * max_side.min(width) as f32) as usize;
    let h = 1 + (rng.next_f32() * max_side.min(height) as f32) as usize;
    let (w, h) = (w.min(width), h.min(height));
    let x0 = (rng.next_f32() * (width - w + 1) as f32) as usize;
    let y0 = (rng.next_f32() * (height - h + 1) as f32) as usize;
    CellRect::new(x0.min(width - w), y0.min(height - h), w, h)
}

/// Writes `values` (row-major, the rectangle's) into the grid's values and into `prepared`.
fn apply_update(
    all: &mut [f32],
    width: usize,
    prepared: &mut PreparedGrid,
    rect: CellRect,
    values: &[f32],
) {
    for y in rect.y0..rect.y1() {
        for x in rect.x0..rect.x1() {
            all[y * width + x] = values[(y - rect.y0) * rect.width + x - rect.x0];
        }
    }
    prepared.update(rect, values).unwrap();
}

#[test]
fn an_updated_grid_equals_one_prepared_anew() {
    let mut rng = Rng(0xabc);
    for round in 0..60 {
        let (width, height) = (20 + round % 23, 15 + round % 17);
        let mut values = random_values(&mut rng, width * height);
        let radius_cells = [0.0, 1.0, 1.5, 2.3, 3.0][round % 5];
        let config = PlannerConfig {
            inflation_radius_m: radius_cells * 0.05,
            ..PlannerConfig::default()
        };
        let grid = |values: &[f32]| prepared_5cm(width, height, values, &config);
        let mut updated = grid(&values);
        for _ in 0..5 {
            let rect = random_rect(&mut rng, width, height, 9);
            let patch = random_values(&mut rng, rect.width * rect.height);
            apply_update(&mut values, width, &mut updated, rect, &patch);
        }
        let fresh = grid(&values);
        for y in 0..height {
            for x in 0..width {
                let cell = Index::new(x, y);
                assert_eq!(updated.class(cell), fresh.class(cell), "{cell:?}");
                assert_eq!(
                    updated.clearance_m(cell),
                    fresh.clearance_m(cell),
                    "{cell:?}"
                );
                assert_eq!(updated.step_factor(cell), fresh.step_factor(cell));
                for (dx, dy) in prepared::MOVES {
                    let (Some(nx), Some(ny)) = (x.checked_add_signed(dx), y.checked_add_signed(dy))
                    else {
                        continue;
                    };
                    let next = Index::new(nx, ny);
                    assert_eq!(
                        updated.edge_cost(cell, next),
                        fresh.edge_cost(cell, next),
                        "round {round}: {cell:?} -> {next:?}"
                    );
                }
            }
        }
        assert_eq!(updated.free_moves, fresh.free_moves, "round {round}");
        assert_eq!(updated.free_moves_in, fresh.free_moves_in, "round {round}");
        assert_eq!(updated.clearance_sq, fresh.clearance_sq, "round {round}");
        assert!(updated.min_step_factor <= fresh.min_step_factor);
        assert!(updated.max_step_factor >= fresh.max_step_factor);
    }
}

#[test]
fn updates_outside_the_grid_or_of_the_wrong_size_are_refused() {
    let values = vec![1.0; 12];
    let grid = TraversabilityGrid {
        width: 4,
        height: 3,
        resolution_m: 0.1,
        values: &values,
    };
    let mut prepared = PreparedGrid::new(&grid, &PlannerConfig::default()).unwrap();
    let outside = prepared
        .update(CellRect::new(3, 0, 2, 1), &[1.0, 1.0])
        .unwrap_err();
    assert_eq!(
        outside.to_string(),
        "an update of cells 3..5 x 0..1 reaches outside the 4 x 3 cell grid"
    );
    assert!(matches!(
        prepared.update(CellRect::new(0, 0, 2, 2), &[1.0; 3]),
        Err(PrepareError::ValueCount { actual: 3, .. })
    ));
    assert_eq!(prepared.revision, 0, "a refused update changes nothing");
}

/// A robot walking to a fixed goal while its map changes around it: each plan that remembers
/// must cost exactly what a fresh Dijkstra on a freshly prepared grid costs.
#[test]
fn remembering_plans_cost_what_fresh_plans_cost_as_the_map_changes() {
    let mut rng = Rng(0xfeed);
    let (mut plans, mut repaired, mut saved) = (0, 0, 0i64);
    for round in 0..150 {
        let (width, height) = (30 + round % 11, 25 + round % 7);
        let mut values = random_values(&mut rng, width * height);
        let config = PlannerConfig {
            inflation_radius_m: [0.0, 0.05, 0.08][round % 3],
            ..PlannerConfig::default()
        };
        let prepare = |values: &[f32]| prepared_5cm(width, height, values, &config);
        let mut prepared = prepare(&values);
        let mut memory = GoalMemory::new();
        let mut remembering = Planner::new();
        let mut fresh = Planner::new();
        let cell = |rng: &mut Rng| {
            Index::new(
                (rng.next_f32() * width as f32) as usize,
                (rng.next_f32() * height as f32) as usize,
            )
        };
        let goal = cell(&mut rng);
        let mut start = cell(&mut rng);
        for step in 0..25 {
            if step % 2 == 1 {
                // The map changes: better, worse, unknown, impassable, in patches.
                let rect = random_rect(&mut rng, width, height, 8);
                let patch = random_values(&mut rng, rect.width * rect.height);
                apply_update(&mut values, width, &mut prepared, rect, &patch);
            }
            let expected = fresh.plan_with(&prepare(&values), start, goal, Algorithm::Dijkstra);
            let got = remembering.plan_remembering(&prepared, start, goal, &mut memory);
            match (&expected, &got) {
                (Ok(e), Ok(g)) => {
                    plans += 1;
                    assert!(
                        (e.cost - g.cost).abs() <= 1e-9 * e.cost.max(1.0),
                        "round {round} step {step}: remembering {} vs fresh {}",
                        g.cost,
                        e.cost
                    );
                    saved += e.expanded as i64 - g.expanded as i64;
                    // The robot walks a few cells along its path.
                    start = g.cells[(g.cells.len() - 1).min(3)];
                }
                (Err(e), Err(g)) => {
                    assert_eq!(
                        std::mem::discriminant(e),
                        std::mem::discriminant(g),
                        "{e} vs {g}"
                    );
                    start = cell(&mut rng);
                }
                _ => panic!("round {round} step {step}: {expected:?} vs {got:?}"),
            }
        }
        repaired += memory.stats().1;
    }
    assert!(plans > 1000, "only {plans} plans found a path");
    assert!(repaired > 0, "no update ever lowered a learned bound");
    assert!(saved > 0, "remembering never saved work ({saved})");
}

#[test]
fn the_width_divider_divides_exactly() {
    let mut rng = Rng(99);
    for width in [
        1usize,
        2,
        3,
        7,
        640,
        1000,
        1200,
        4093,
        65_536,
        1 << 20,
        u32::MAX as usize - 1,
    ] {
        let divider = prepared::WidthDivider::new(width);
        let edges = [
            0usize,
            1,
            width - 1,
            width,
            width + 1,
            u32::MAX as usize - 1,
        ];
        let random = (0..2000).map(|_| (rng.next_f32() as f64 * u32::MAX as f64) as usize);
        for id in edges.into_iter().chain(random) {
            assert_eq!(
                divider.coordinates(id),
                (id % width, id / width),
                "{id} / {width}"
            );
        }
    }
}

/// Costs that rose stay lower bounds but loose ones: a wall across the remembered way makes A*
/// search widely once, and the memory is then built anew (and the search is narrow again).
#[test]
fn a_memory_made_loose_by_a_new_wall_is_built_anew() {
    let (width, height) = (400, 300);
    let mut values = vec![1.0f32; width * height];
    let config = no_inflation();
    let mut prepared = prepared_5cm(width, height, &values, &config);
    let (start, goal) = (Index::new(10, 150), Index::new(390, 150));
    let mut memory = GoalMemory::new();
    let mut planner = Planner::new();
    build_memory(&mut planner, &prepared, start, goal, &mut memory);
    assert_eq!(memory.stats().0, 1, "built on the second plan");
    // A wall at x = 200 from y = 20 to the top: the way round is far below.
    let rect = CellRect::new(200, 20, 1, height - 20);
    let wall = vec![0.0; rect.height];
    apply_update(&mut values, width, &mut prepared, rect, &wall);
    let wide = planner
        .plan_remembering(&prepared, start, goal, &mut memory)
        .unwrap();
    let fresh = Planner::new()
        .plan_with(
            &prepared_5cm(width, height, &values, &config),
            start,
            goal,
            Algorithm::Dijkstra,
        )
        .unwrap();
    assert!((wide.cost - fresh.cost).abs() <= 1e-9 * fresh.cost);
    assert!(
        wide.expanded > 20 * wide.cells.len() + 20_000,
        "{}",
        wide.expanded
    );
    let narrow = planner
        .plan_remembering(&prepared, start, goal, &mut memory)
        .unwrap();
    assert_eq!(memory.stats().0, 2, "built anew after the wide search");
    assert!((narrow.cost - fresh.cost).abs() <= 1e-9 * fresh.cost);
    assert!(
        narrow.expanded < 2 * narrow.cells.len(),
        "{}",
        narrow.expanded
    );

    // The wall closes: the first plan searches the whole near side in vain, and the memory is
    // built anew; from then on it knows the goal is out of reach, at no cost.
    let gap = CellRect::new(200, 0, 1, 20);
    apply_update(&mut values, width, &mut prepared, gap, &[0.0; 20]);
    for (plan, builds) in [(1, 2), (2, 3), (3, 3)] {
        let result = planner.plan_remembering(&prepared, start, goal, &mut memory);
        assert!(
            matches!(result, Err(PlanError::Unreachable { .. })),
            "plan {plan}: {result:?}"
        );
        assert_eq!(memory.stats().0, builds, "plan {plan}");
    }
}

/// A clone is another grid: a memory built on one starts afresh on the other, even when both
/// have had the same number of updates.
#[test]
fn a_memory_does_not_follow_a_clone_of_its_grid() {
    let (width, height) = (60, 40);
    let mut values = vec![1.0f32; width * height];
    let wall = CellRect::new(30, 0, 1, height - 2);
    for y in wall.y0..wall.y1() {
        values[y * width + wall.x0] = 0.0;
    }
    let config = no_inflation();
    let mut walled = prepared_5cm(width, height, &values, &config);
    let (start, goal) = (Index::new(2, 10), Index::new(57, 10));
    let mut memory = GoalMemory::new();
    let mut planner = Planner::new();
    build_memory(&mut planner, &walled, start, goal, &mut memory);
    // The clone loses its wall; the original has an update elsewhere, and the memory follows
    // the original to the same revision as the clone's.
    let mut open = walled.clone();
    let mut open_values = values.clone();
    apply_update(
        &mut open_values,
        width,
        &mut open,
        wall,
        &vec![1.0; wall.height],
    );
    let corner = CellRect::new(0, 0, 1, 1);
    apply_update(&mut values, width, &mut walled, corner, &[1.0]);
    planner
        .plan_remembering(&walled, start, goal, &mut memory)
        .unwrap();
    let on_open = planner
        .plan_remembering(&open, start, goal, &mut memory)
        .unwrap();
    let fresh = Planner::new()
        .plan_with(&open, start, goal, Algorithm::Dijkstra)
        .unwrap();
    assert!(
        (on_open.cost - fresh.cost).abs() <= 1e-9 * fresh.cost,
        "{} vs {}",
        on_open.cost,
        fresh.cost
    );
}

/// The benchmark maps (`benches/planner.rs`).
#[path = "../../benches/support/maps.rs"]
#[allow(dead_code)]
mod maps;

/// How far any heuristic that knows the walls but not the ground's cost can take A*, on the
/// benchmark maps: the exact geometric cost to the goal around every obstacle, at the cheapest
/// step factor (one backward search on the map with every passable cell made flat). It is a
/// consistent lower bound, so A* on it must find Dijkstra's cost; and on "maze" it still expands
/// nearly all that Dijkstra does, because the path's cost is set by the ground (an average step
/// factor of about 1.5) as much as by the walls. BENCHMARKS.md quotes these figures; run with
/// `--nocapture` to see them.
#[test]
fn a_heuristic_that_knows_every_wall_still_searches_most_of_the_maze() {
    use maps::{RESOLUTION_M, SIDE, Walls, make_map};
    for walls in [Walls::Detour, Walls::Maze] {
        let values = make_map(walls);
        let config = PlannerConfig::default();
        let grid = |values| TraversabilityGrid {
            width: SIDE,
            height: SIDE,
            resolution_m: RESOLUTION_M,
            values,
        };
        let real = PreparedGrid::new(&grid(&values), &config).expect("valid grid");
        let flat: Vec<f32> = values
            .iter()
            .map(|&v| match v {
                v if v.is_nan() || f64::from(v) > config.impassable_threshold => 1.0,
                v => v,
            })
            .collect();
        let flat = PreparedGrid::new(&grid(&flat), &config).expect("valid grid");
        let (start, goal) = (Index::new(10, 10), Index::new(989, 989));
        let mut planner = Planner::with_capacity(SIDE * SIDE);
        let mut walls_only = GoalMemory::new();
        build_memory(&mut planner, &flat, start, goal, &mut walls_only);
        let dijkstra = planner
            .plan_with(&real, start, goal, Algorithm::Dijkstra)
            .expect("a path");
        let octile = planner
            .plan_with(&real, start, goal, Algorithm::AStar)
            .expect("a path");
        let (start_id, goal_id) = (start.y * SIDE + start.x, goal.y * SIDE + goal.x);
        let bounded = planner
            .plan_with_bounds(&real, start_id, goal_id, walls_only.cost_to_go())
            .expect("a path");
        eprintln!(
            "{walls:?}: expanded by Dijkstra {}, by A* on octile distance {}, by A* knowing every \
             wall {}; the start's bound over the path's cost: octile {:.2}, walls {:.2}",
            dijkstra.expanded,
            octile.expanded,
            bounded.expanded,
            search::Heuristic::new(&real, goal, Algorithm::AStar, &[])
                .at::<false>(start.x, start.y, 0)
                / dijkstra.cost,
            walls_only.cost_to_go()[start_id] / dijkstra.cost,
        );
        for path in [&octile, &bounded] {
            assert!((path.cost - dijkstra.cost).abs() <= 1e-9 * dijkstra.cost);
        }
        assert!(bounded.expanded <= octile.expanded);
        if let Walls::Maze = walls {
            assert!(bounded.expanded * 100 >= dijkstra.expanded * 95);
        }
    }
}

#[test]
fn paths_keep_turning_room_from_a_bank_where_there_is_some_and_still_pass_narrow_gaps() {
    // A bank along the top; start and goal 0.5 m from it (outside the 0.4 m inflation, inside
    // the 0.6 m comfort radius), 3 m apart. 0.1 m cells.
    let mut rows = vec!["#".repeat(40)];
    for _ in 0..4 {
        rows.push(".".repeat(40));
    }
    rows.push(format!(
        "{}S{}G{}",
        ".".repeat(4),
        ".".repeat(30),
        ".".repeat(4)
    ));
    for _ in 0..8 {
        rows.push(".".repeat(40));
    }
    let map = Map::parse(&rows.join("\n"));
    let resolution_m = 0.1;
    // The cost on and off, whatever the default (see `PlannerConfig::comfort_cost`).
    let on_config = PlannerConfig {
        comfort_cost: 1.0,
        ..PlannerConfig::default()
    };
    // Clearances as the grid with the cost keeps them (exact out to the comfort radius).
    let prepared = map.prepare(resolution_m, &on_config);
    let farthest = |config: &PlannerConfig| {
        let path = map.plan(resolution_m, config).unwrap();
        path.cells
            .iter()
            .map(|&c| prepared.clearance_m(c).unwrap())
            .fold(0.0, f64::max)
    };
    let off = farthest(&PlannerConfig {
        comfort_cost: 0.0,
        ..on_config
    });
    let on = farthest(&on_config);
    // Without the comfort cost the path runs along the bank at 0.5 m; with it, it steps out to
    // the comfort radius (0.6 m) on the way.
    assert!(off < 0.55, "{off}");
    assert!(on >= 0.6 - 1e-9, "{on}");

    // A gap through a wall, 10 cells (1 m) wide: its middle lies 0.5 m from either side,
    // inside the comfort radius and outside the inflation. It stays passable.
    let mut rows = vec![".".repeat(20); 6];
    rows[1] = format!("{}G{}", ".".repeat(9), ".".repeat(10));
    rows[3] = format!("{}{}{}", "#".repeat(5), ".".repeat(10), "#".repeat(5));
    rows[5] = format!("{}S{}", ".".repeat(9), ".".repeat(10));
    let gap = Map::parse(&rows.join("\n"));
    let through = gap.plan(resolution_m, &on_config).unwrap();
    assert!(through.cells.iter().any(|c| c.y == 2), "{through:?}");
}
