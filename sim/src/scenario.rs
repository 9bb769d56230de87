//! Scenario files: the contract of `../shared/scenario-format.md`, loaded and validated.
//!
//! The file is parsed into a `toml::Table` first and walked by hand rather than deserialised with
//! serde derive: walking it ourselves gives every error its exact field path
//! (`region[2].shape.circle.radius_m`) and lets us say what was expected in the contract's words.
//!
//! Unknown keys are not errors: the contract only ever adds optional fields, so a file written for
//! a newer version must still load here. They are collected in [`Scenario::warnings`] (the `sim`
//! binary prints them) so that a typo does not pass silently.
//!
//! Region indices in field paths count from 0 in file order.

use std::path::{Path, PathBuf};

use serde::Serialize;
use thiserror::Error;
use toml::{Table, Value};

/// A file that breaks the contract: which file, where in it, and what was expected there.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{}: {field_path}: expected {expected}", file.display())]
pub struct ScenarioError {
    pub file: PathBuf,
    /// Dotted path of the offending field, e.g. `region[2].shape.circle.radius_m`; `(file)` for
    /// the file as a whole.
    pub field_path: String,
    /// What the contract wants there, and what was found.
    pub expected: String,
}

/// What the ground or a region is made of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Surface {
    Soil,
    Rock,
    Plants,
    Water,
    Obstacle,
}

impl Surface {
    pub const ALL: [Surface; 5] = [
        Surface::Soil,
        Surface::Rock,
        Surface::Plants,
        Surface::Water,
        Surface::Obstacle,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Surface::Soil => "soil",
            Surface::Rock => "rock",
            Surface::Plants => "plants",
            Surface::Water => "water",
            Surface::Obstacle => "obstacle",
        }
    }

    pub fn from_name(name: &str) -> Option<Surface> {
        Surface::ALL.into_iter().find(|s| s.name() == name)
    }

    /// The rendered colour when the file gives none.
    pub fn default_color(self) -> [u8; 3] {
        match self {
            Surface::Soil => [122, 88, 58],
            Surface::Rock => [118, 116, 112],
            Surface::Plants => [62, 138, 48],
            Surface::Water => [22, 42, 92],
            Surface::Obstacle => [165, 165, 168],
        }
    }
}

/// A region's outline, in world metres.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    Rect { min_m: [f64; 2], max_m: [f64; 2] },
    Circle { center_m: [f64; 2], radius_m: f64 },
    Polygon { points_m: Vec<[f64; 2]> },
}

impl Shape {
    /// Whether `p` lies inside or on the border (borders belong to the region, so that a region
    /// touching the world's edge covers it).
    pub fn contains(&self, p: [f64; 2]) -> bool {
        match self {
            Shape::Rect { min_m, max_m } => {
                p[0] >= min_m[0] && p[0] <= max_m[0] && p[1] >= min_m[1] && p[1] <= max_m[1]
            }
            Shape::Circle { center_m, radius_m } => {
                let (dx, dy) = (p[0] - center_m[0], p[1] - center_m[1]);
                dx * dx + dy * dy <= radius_m * radius_m
            }
            Shape::Polygon { points_m } => polygon_contains(points_m, p),
        }
    }

    /// Axis-aligned bounds `(min, max)`.
    pub fn bounds(&self) -> ([f64; 2], [f64; 2]) {
        match self {
            Shape::Rect { min_m, max_m } => (*min_m, *max_m),
            Shape::Circle { center_m, radius_m } => (
                [center_m[0] - radius_m, center_m[1] - radius_m],
                [center_m[0] + radius_m, center_m[1] + radius_m],
            ),
            Shape::Polygon { points_m } => {
                let mut lo = [f64::INFINITY; 2];
                let mut hi = [f64::NEG_INFINITY; 2];
                for p in points_m {
                    for k in 0..2 {
                        lo[k] = lo[k].min(p[k]);
                        hi[k] = hi[k].max(p[k]);
                    }
                }
                (lo, hi)
            }
        }
    }

    /// Where a slope is zero: the first vertex, `min_m` or the centre.
    pub fn slope_origin(&self) -> [f64; 2] {
        match self {
            Shape::Rect { min_m, .. } => *min_m,
            Shape::Circle { center_m, .. } => *center_m,
            Shape::Polygon { points_m } => points_m.first().copied().unwrap_or([0.0, 0.0]),
        }
    }
}

/// Even-odd rule, with points on an edge counted as inside.
fn polygon_contains(points: &[[f64; 2]], p: [f64; 2]) -> bool {
    let n = points.len();
    let mut inside = false;
    for i in 0..n {
        let a = points[i];
        let b = points[(i + 1) % n];
        if on_segment(a, b, p) {
            return true;
        }
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
            if p[0] < x {
                inside = !inside;
            }
        }
    }
    inside
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

fn on_segment(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> bool {
    let len = (b[0] - a[0]).hypot(b[1] - a[1]);
    cross(a, b, p).abs() <= 1e-12 * len.max(1.0)
        && p[0] >= a[0].min(b[0]) - 1e-12
        && p[0] <= a[0].max(b[0]) + 1e-12
        && p[1] >= a[1].min(b[1]) - 1e-12
        && p[1] <= a[1].max(b[1]) + 1e-12
}

fn segments_intersect(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> bool {
    let d1 = cross(c, d, a);
    let d2 = cross(c, d, b);
    let d3 = cross(a, b, c);
    let d4 = cross(a, b, d);
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    on_segment(c, d, a) || on_segment(c, d, b) || on_segment(a, b, c) || on_segment(a, b, d)
}

/// Whether a closed polygon is simple: non-zero area, and no two non-adjacent edges touch.
pub fn polygon_is_simple(points: &[[f64; 2]]) -> bool {
    let n = points.len();
    if n < 3 {
        return false;
    }
    let area2: f64 = (0..n)
        .map(|i| {
            let (a, b) = (points[i], points[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum();
    if area2.abs() <= 1e-12 {
        return false;
    }
    for i in 0..n {
        let (a, b) = (points[i], points[(i + 1) % n]);
        if a == b {
            return false;
        }
        for j in i + 1..n {
            let adjacent = j == i + 1 || (i == 0 && j == n - 1);
            if adjacent {
                continue;
            }
            if segments_intersect(a, b, points[j], points[(j + 1) % n]) {
                return false;
            }
        }
    }
    true
}

/// The `[robot]` table with every default applied; angles in radians.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotSpec {
    pub start_m: [f64; 2],
    pub start_heading_rad: f64,
    pub goal_m: [f64; 2],
    pub goal_tolerance_m: f64,
    pub mass_kg: f64,
    pub body_length_m: f64,
    pub body_width_m: f64,
    pub max_speed_mps: f64,
    pub max_wade_depth_m: f64,
    pub min_support_stiffness_n_per_m: f64,
    pub max_slope_rad: f64,
}

/// A decoded grayscale heightmap, values normalised to 0..1, row 0 at the top (`y = size_y`).
#[derive(Debug, Clone, PartialEq)]
pub struct HeightmapImage {
    pub width: usize,
    pub height: usize,
    pub bit_depth: u8,
    pub values: Vec<f32>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HeightmapSpec {
    /// As written in the file.
    pub file: PathBuf,
    /// Resolved against the scenario file's folder.
    pub resolved_path: PathBuf,
    pub height_range_m: [f64; 2],
    #[serde(skip)]
    pub image: HeightmapImage,
}

/// The `[ground]` table with every default applied.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GroundSpec {
    pub surface: Surface,
    pub height_m: f64,
    pub stiffness_n_per_m: f64,
    pub roughness_m: f64,
    pub color: [u8; 3],
    /// Used when the ground's surface is `plants` (the table has no `canopy_m`: region default).
    pub canopy_m: f64,
    /// Used when the ground's surface is `water` (region default).
    pub depth_m: f64,
    pub heightmap: Option<HeightmapSpec>,
}

/// One `[[region]]` with every default applied.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RegionSpec {
    pub name: String,
    pub shape: Shape,
    pub surface: Surface,
    pub height_m: f64,
    pub stiffness_n_per_m: f64,
    pub roughness_m: f64,
    /// `[dz_dx, dz_dy]`.
    pub slope_gradient: Option<[f64; 2]>,
    pub canopy_m: f64,
    pub depth_m: f64,
    pub color: [u8; 3],
}

/// `[sensors.camera]`: overrides of the contract's RGB-D camera defaults.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraSpec {
    pub width: u32,
    pub height: u32,
    pub hfov_rad: f64,
    pub vfov_rad: f64,
    pub rate_hz: f64,
    /// Ahead of the body centre.
    pub mount_forward_m: f64,
    /// Above the ground under the standing robot.
    pub mount_height_m: f64,
    pub pitch_down_rad: f64,
    pub min_depth_m: f64,
    pub max_depth_m: f64,
    /// Depth noise std-dev is `depth_noise_per_m * z^2`.
    pub depth_noise_per_m: f64,
    /// Colour noise std-dev per channel, 0..255 units.
    pub color_noise: f64,
    /// Fraction of depth returns missing on water.
    pub water_dropout: f64,
}

impl Default for CameraSpec {
    fn default() -> Self {
        CameraSpec {
            width: 424,
            height: 240,
            hfov_rad: 87f64.to_radians(),
            vfov_rad: 58f64.to_radians(),
            rate_hz: 6.0,
            mount_forward_m: 0.3,
            mount_height_m: 0.45,
            pitch_down_rad: 35f64.to_radians(),
            min_depth_m: 0.3,
            max_depth_m: 6.0,
            depth_noise_per_m: 0.01,
            color_noise: 8.0,
            water_dropout: 0.3,
        }
    }
}

/// `[sensors.probe]`: overrides of the contract's probe defaults.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProbeSpec {
    pub duration_s: f64,
    pub sample_rate_hz: f64,
    pub force_noise_n: f64,
    pub max_force_n: f64,
    pub push_m: f64,
    /// The tip gives up when the first support lies deeper than this below the visible surface.
    pub max_below_surface_m: f64,
    pub canopy_drag_n: f64,
}

impl Default for ProbeSpec {
    fn default() -> Self {
        ProbeSpec {
            duration_s: 3.0,
            sample_rate_hz: 100.0,
            force_noise_n: 3.0,
            max_force_n: 450.0,
            push_m: 0.02,
            max_below_surface_m: 0.15,
            canopy_drag_n: 2.0,
        }
    }
}

/// `[sensors.odometry]`: drift of the base's odometry (off by default: odometry is exact).
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct OdometrySpec {
    /// Std-dev of the distance scale error, drawn once per run (0.02 = 2 %).
    pub scale_error_std: f64,
    /// Heading random walk, radians per square root of metre walked.
    pub heading_drift_rad_per_sqrt_m: f64,
}

/// The optional `[sensors]` table.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct SensorSpec {
    pub camera: CameraSpec,
    pub probe: ProbeSpec,
    pub odometry: OdometrySpec,
}

/// A validated scenario with every default applied.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scenario {
    /// The file it came from (for messages).
    pub file: PathBuf,
    pub name: String,
    pub description: String,
    pub size_m: [f64; 2],
    pub seed: u64,
    pub time_limit_s: f64,
    pub robot: RobotSpec,
    pub ground: GroundSpec,
    pub regions: Vec<RegionSpec>,
    pub sensors: SensorSpec,
    /// Keys this version does not know, and keys that mean nothing for their surface.
    pub warnings: Vec<String>,
}

impl Scenario {
    /// Reads, parses and validates a scenario file (heightmaps resolve against its folder).
    pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|e| ScenarioError {
            file: path.to_path_buf(),
            field_path: "(file)".into(),
            expected: format!("a readable scenario file ({e})"),
        })?;
        let base_dir = path.parent().unwrap_or(Path::new("."));
        Scenario::from_toml_str(&text, path, base_dir)
    }

    /// Parses and validates scenario text. `file` names it in messages; `base_dir` is where a
    /// heightmap's relative path starts.
    pub fn from_toml_str(
        text: &str,
        file: &Path,
        base_dir: &Path,
    ) -> Result<Scenario, ScenarioError> {
        let table: Table = text.parse::<Table>().map_err(|e| ScenarioError {
            file: file.to_path_buf(),
            field_path: "(file)".into(),
            expected: format!("valid TOML: {}", e.to_string().trim()),
        })?;
        let mut cx = Cx {
            file,
            warnings: Vec::new(),
        };
        let scenario = parse_scenario(&table, &mut cx, base_dir)?;
        Ok(scenario)
    }

    /// The surface at a point from the regions alone (later regions win), for validation and
    /// quick look-ups; the world has the full terrain.
    pub fn surface_at(&self, p: [f64; 2]) -> Surface {
        self.regions
            .iter()
            .rev()
            .find(|r| r.shape.contains(p))
            .map_or(self.ground.surface, |r| r.surface)
    }
}

/// The parsing context: the file's name for errors, and the warnings collected so far.
struct Cx<'a> {
    file: &'a Path,
    warnings: Vec<String>,
}

impl Cx<'_> {
    fn err(&self, path: &str, expected: impl Into<String>) -> ScenarioError {
        ScenarioError {
            file: self.file.to_path_buf(),
            field_path: path.to_string(),
            expected: expected.into(),
        }
    }
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

fn describe(v: &Value) -> String {
    match v {
        Value::String(s) => format!("found string {s:?}"),
        Value::Integer(i) => format!("found integer {i}"),
        Value::Float(f) => format!("found float {f}"),
        Value::Boolean(b) => format!("found boolean {b}"),
        Value::Datetime(d) => format!("found datetime {d}"),
        Value::Array(a) => format!("found an array of {} items", a.len()),
        Value::Table(_) => "found a table".to_string(),
    }
}

/// Reads one table, remembering which keys were asked for so that the rest can be warned about.
struct Reader<'t> {
    table: &'t Table,
    path: String,
    known: Vec<&'static str>,
}

impl<'t> Reader<'t> {
    fn new(table: &'t Table, path: &str) -> Self {
        Reader {
            table,
            path: path.to_string(),
            known: Vec::new(),
        }
    }

    fn path_of(&self, key: &str) -> String {
        join(&self.path, key)
    }

    fn get(&mut self, key: &'static str) -> Option<&'t Value> {
        self.known.push(key);
        self.table.get(key)
    }

    fn required(
        &mut self,
        key: &'static str,
        cx: &Cx,
        what: &str,
    ) -> Result<&'t Value, ScenarioError> {
        let path = self.path_of(key);
        self.get(key)
            .ok_or_else(|| cx.err(&path, format!("{what} (required key missing)")))
    }

    fn number(&mut self, key: &'static str, cx: &Cx, default: f64) -> Result<f64, ScenarioError> {
        match self.get(key) {
            None => Ok(default),
            Some(v) => as_number(v, &self.path_of(key), cx),
        }
    }

    /// A number that must be `>= 0`.
    fn non_negative(
        &mut self,
        key: &'static str,
        cx: &Cx,
        default: f64,
    ) -> Result<f64, ScenarioError> {
        let v = self.number(key, cx, default)?;
        if v < 0.0 {
            return Err(cx.err(&self.path_of(key), format!("a number >= 0, found {v}")));
        }
        Ok(v)
    }

    /// A number that must be `> 0`.
    fn positive(&mut self, key: &'static str, cx: &Cx, default: f64) -> Result<f64, ScenarioError> {
        let v = self.number(key, cx, default)?;
        if v <= 0.0 {
            return Err(cx.err(&self.path_of(key), format!("a number > 0, found {v}")));
        }
        Ok(v)
    }

    fn color(&mut self, key: &'static str, cx: &Cx) -> Result<Option<[u8; 3]>, ScenarioError> {
        let Some(v) = self.get(key) else {
            return Ok(None);
        };
        let path = self.path_of(key);
        let expected = "a colour [r, g, b] of three integers 0..255";
        let Value::Array(items) = v else {
            return Err(cx.err(&path, format!("{expected}, {}", describe(v))));
        };
        if items.len() != 3 {
            return Err(cx.err(&path, format!("{expected}, {}", describe(v))));
        }
        let mut rgb = [0u8; 3];
        for (i, item) in items.iter().enumerate() {
            match item {
                Value::Integer(c) if (0..=255).contains(c) => rgb[i] = *c as u8,
                other => {
                    return Err(cx.err(
                        &format!("{path}[{i}]"),
                        format!("an integer 0..255, {}", describe(other)),
                    ));
                }
            }
        }
        Ok(Some(rgb))
    }

    fn table(&mut self, key: &'static str, cx: &Cx) -> Result<Option<&'t Table>, ScenarioError> {
        match self.get(key) {
            None => Ok(None),
            Some(Value::Table(t)) => Ok(Some(t)),
            Some(v) => Err(cx.err(&self.path_of(key), format!("a table, {}", describe(v)))),
        }
    }

    /// Warns about every key nobody asked for.
    fn finish(self, cx: &mut Cx) {
        for key in self.table.keys() {
            if !self.known.contains(&key.as_str()) {
                let path = join(&self.path, key);
                cx.warnings.push(format!("{path}: unknown key, ignored"));
            }
        }
    }
}

fn as_number(v: &Value, path: &str, cx: &Cx) -> Result<f64, ScenarioError> {
    match v {
        Value::Float(f) if f.is_finite() => Ok(*f),
        Value::Integer(i) => Ok(*i as f64),
        Value::Float(f) => Err(cx.err(path, format!("a finite number, found {f}"))),
        other => Err(cx.err(path, format!("a number, {}", describe(other)))),
    }
}

fn as_point(v: &Value, path: &str, cx: &Cx) -> Result<[f64; 2], ScenarioError> {
    let expected = "a point [x, y] of two numbers (metres)";
    match v {
        Value::Array(items) if items.len() == 2 => Ok([
            as_number(&items[0], &format!("{path}[0]"), cx)?,
            as_number(&items[1], &format!("{path}[1]"), cx)?,
        ]),
        other => Err(cx.err(path, format!("{expected}, {}", describe(other)))),
    }
}

fn as_str<'v>(v: &'v Value, path: &str, cx: &Cx, expected: &str) -> Result<&'v str, ScenarioError> {
    match v {
        Value::String(s) => Ok(s),
        other => Err(cx.err(path, format!("{expected}, {}", describe(other)))),
    }
}

fn as_surface(v: &Value, path: &str, cx: &Cx) -> Result<Surface, ScenarioError> {
    let expected = "a surface: one of \"soil\", \"rock\", \"plants\", \"water\", \"obstacle\"";
    let s = as_str(v, path, cx, expected)?;
    Surface::from_name(s)
        .ok_or_else(|| cx.err(path, format!("{expected}, found unknown surface {s:?}")))
}

fn parse_scenario(table: &Table, cx: &mut Cx, base_dir: &Path) -> Result<Scenario, ScenarioError> {
    let mut top = Reader::new(table, "");

    let name_v = top.required("name", cx, "a scenario name matching [a-z0-9-]+")?;
    let name = as_str(name_v, "name", cx, "a scenario name matching [a-z0-9-]+")?.to_string();
    if name.is_empty()
        || !name
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-')
    {
        return Err(cx.err(
            "name",
            format!("a scenario name matching [a-z0-9-]+, found {name:?}"),
        ));
    }
    let description = match top.get("description") {
        None => String::new(),
        Some(v) => as_str(v, "description", cx, "a string")?.to_string(),
    };
    let size_v = top.required(
        "size_m",
        cx,
        "the world size [x, y] in metres, each in (0, 500]",
    )?;
    let size_m = as_point(size_v, "size_m", cx).map_err(|e| {
        cx.err(
            &e.field_path,
            format!(
                "the world size [x, y] in metres, each in (0, 500] ({})",
                e.expected
            ),
        )
    })?;
    for (k, s) in size_m.iter().enumerate() {
        if !(*s > 0.0 && *s <= 500.0) {
            return Err(cx.err(
                &format!("size_m[{k}]"),
                format!("a size in (0, 500] metres, found {s}"),
            ));
        }
    }
    let seed = match top.get("seed") {
        None => 0,
        // Negative seeds are accepted as their two's complement bits: every integer is a seed.
        Some(Value::Integer(i)) => *i as u64,
        Some(v) => return Err(cx.err("seed", format!("an integer, {}", describe(v)))),
    };
    let time_limit_s = top.positive("time_limit_s", cx, 600.0)?;

    let robot_v = top.required("robot", cx, "a [robot] table")?;
    let Value::Table(robot_t) = robot_v else {
        return Err(cx.err("robot", format!("a [robot] table, {}", describe(robot_v))));
    };
    let robot = parse_robot(robot_t, cx)?;

    let ground = match top.table("ground", cx)? {
        Some(t) => parse_ground(t, cx, base_dir)?,
        None => parse_ground(&Table::new(), cx, base_dir)?,
    };

    let mut regions = Vec::new();
    match top.get("region") {
        None => {}
        Some(Value::Array(items)) => {
            for (i, item) in items.iter().enumerate() {
                let path = format!("region[{i}]");
                let Value::Table(t) = item else {
                    return Err(cx.err(&path, format!("a [[region]] table, {}", describe(item))));
                };
                let region = parse_region(t, &path, &ground, size_m, cx)?;
                if let Some(j) = regions
                    .iter()
                    .position(|r: &RegionSpec| r.name == region.name)
                {
                    return Err(cx.err(
                        &join(&path, "name"),
                        format!("a region name unique within the file, found {:?} again (first at region[{j}])", region.name),
                    ));
                }
                regions.push(region);
            }
        }
        Some(v) => {
            return Err(cx.err(
                "region",
                format!("an array of [[region]] tables, {}", describe(v)),
            ));
        }
    }

    let sensors = match top.table("sensors", cx)? {
        Some(t) => parse_sensors(t, cx)?,
        None => SensorSpec::default(),
    };
    top.finish(cx);

    let scenario = Scenario {
        file: cx.file.to_path_buf(),
        name,
        description,
        size_m,
        seed,
        time_limit_s,
        robot,
        ground,
        regions,
        sensors,
        warnings: std::mem::take(&mut cx.warnings),
    };
    check_placement(&scenario, cx)?;
    Ok(scenario)
}

/// Start and goal must lie in the world and outside every obstacle.
fn check_placement(s: &Scenario, cx: &Cx) -> Result<(), ScenarioError> {
    for (key, p) in [("start_m", s.robot.start_m), ("goal_m", s.robot.goal_m)] {
        let path = format!("robot.{key}");
        if !(p[0] >= 0.0 && p[0] <= s.size_m[0] && p[1] >= 0.0 && p[1] <= s.size_m[1]) {
            return Err(cx.err(
                &path,
                format!(
                    "a point inside the world [0, {}] x [0, {}], found [{}, {}]",
                    s.size_m[0], s.size_m[1], p[0], p[1]
                ),
            ));
        }
        if let Some((i, r)) = s
            .regions
            .iter()
            .enumerate()
            .rev()
            .find(|(_, r)| r.shape.contains(p))
            && r.surface == Surface::Obstacle
        {
            {
                return Err(cx.err(
                    &path,
                    format!("a point outside every obstacle, found [{}, {}] inside obstacle region[{i}] {:?}", p[0], p[1], r.name),
                ));
            }
        }
    }
    Ok(())
}

fn parse_robot(t: &Table, cx: &mut Cx) -> Result<RobotSpec, ScenarioError> {
    let mut r = Reader::new(t, "robot");
    let start_m = as_point(
        r.required("start_m", cx, "the start [x, y] of the body centre")?,
        "robot.start_m",
        cx,
    )?;
    let goal_m = as_point(
        r.required("goal_m", cx, "the goal [x, y] of the body centre")?,
        "robot.goal_m",
        cx,
    )?;
    let start_heading_rad = r.number("start_heading_deg", cx, 0.0)?.to_radians();
    let goal_tolerance_m = r.positive("goal_tolerance_m", cx, 0.3)?;
    let mass_kg = r.positive("mass_kg", cx, 25.0)?;
    let body_length_m = r.positive("body_length_m", cx, 0.65)?;
    let body_width_m = r.positive("body_width_m", cx, 0.31)?;
    let max_speed_mps = r.positive("max_speed_mps", cx, 0.4)?;
    let max_wade_depth_m = r.non_negative("max_wade_depth_m", cx, 0.15)?;
    let min_support_stiffness_n_per_m =
        r.non_negative("min_support_stiffness_n_per_m", cx, 2500.0)?;
    let max_slope_deg = r.number("max_slope_deg", cx, 30.0)?;
    if !(0.0..=90.0).contains(&max_slope_deg) {
        return Err(cx.err(
            "robot.max_slope_deg",
            format!("an angle in 0..90 degrees, found {max_slope_deg}"),
        ));
    }
    r.finish(cx);
    Ok(RobotSpec {
        start_m,
        start_heading_rad,
        goal_m,
        goal_tolerance_m,
        mass_kg,
        body_length_m,
        body_width_m,
        max_speed_mps,
        max_wade_depth_m,
        min_support_stiffness_n_per_m,
        max_slope_rad: max_slope_deg.to_radians(),
    })
}

fn parse_ground(t: &Table, cx: &mut Cx, base_dir: &Path) -> Result<GroundSpec, ScenarioError> {
    let mut r = Reader::new(t, "ground");
    let surface = match r.get("surface") {
        None => Surface::Soil,
        Some(v) => as_surface(v, "ground.surface", cx)?,
    };
    if surface == Surface::Obstacle {
        return Err(cx.err(
            "ground.surface",
            "a ground surface other than \"obstacle\" (soil, rock, plants or water)",
        ));
    }
    let height_m = r.number("height_m", cx, 0.0)?;
    let stiffness_n_per_m = r.non_negative("stiffness_n_per_m", cx, 5000.0)?;
    let roughness_m = r.non_negative("roughness_m", cx, 0.0)?;
    let color = r.color("color", cx)?.unwrap_or(surface.default_color());
    let heightmap = match r.table("heightmap", cx)? {
        None => None,
        Some(h) => Some(parse_heightmap(h, cx, base_dir)?),
    };
    r.finish(cx);
    Ok(GroundSpec {
        surface,
        height_m,
        stiffness_n_per_m,
        roughness_m,
        color,
        canopy_m: 0.2,
        depth_m: 0.3,
        heightmap,
    })
}

fn parse_heightmap(
    t: &Table,
    cx: &mut Cx,
    base_dir: &Path,
) -> Result<HeightmapSpec, ScenarioError> {
    let mut r = Reader::new(t, "ground.heightmap");
    let file_v = r.required("file", cx, "a PNG path relative to the scenario file")?;
    let file = PathBuf::from(as_str(
        file_v,
        "ground.heightmap.file",
        cx,
        "a PNG path relative to the scenario file",
    )?);
    let range_v = r.required("height_range_m", cx, "[low, high] heights in metres")?;
    let height_range_m = as_point(range_v, "ground.heightmap.height_range_m", cx)?;
    if height_range_m[1] < height_range_m[0] {
        return Err(cx.err(
            "ground.heightmap.height_range_m",
            format!(
                "[low, high] with low <= high, found [{}, {}]",
                height_range_m[0], height_range_m[1]
            ),
        ));
    }
    r.finish(cx);
    let resolved_path = base_dir.join(&file);
    let bytes = std::fs::read(&resolved_path).map_err(|e| {
        cx.err(
            "ground.heightmap.file",
            format!(
                "an existing PNG file relative to the scenario file, {} is missing ({e})",
                resolved_path.display()
            ),
        )
    })?;
    let image = decode_heightmap(&bytes).map_err(|why| {
        cx.err(
            "ground.heightmap.file",
            format!(
                "an 8 or 16 bit grayscale PNG, {} is not ({why})",
                resolved_path.display()
            ),
        )
    })?;
    Ok(HeightmapSpec {
        file,
        resolved_path,
        height_range_m,
        image,
    })
}

/// Decodes an 8 or 16 bit grayscale PNG into values 0..1.
pub fn decode_heightmap(bytes: &[u8]) -> Result<HeightmapImage, String> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    // Keep 16-bit samples as they are; only unpack sub-byte depths.
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder.read_info().map_err(|e| e.to_string())?;
    let size = reader.output_buffer_size().ok_or("image too large")?;
    let mut buf = vec![0u8; size];
    let info = reader.next_frame(&mut buf).map_err(|e| e.to_string())?;
    if info.color_type != png::ColorType::Grayscale {
        return Err(format!("colour type {:?}", info.color_type));
    }
    let (width, height) = (info.width as usize, info.height as usize);
    if width < 2 || height < 2 {
        return Err("fewer than 2 x 2 pixels".into());
    }
    let values: Vec<f32> = match info.bit_depth {
        png::BitDepth::Eight => (0..width * height)
            .map(|i| {
                let (row, col) = (i / width, i % width);
                f32::from(buf[row * info.line_size + col]) / 255.0
            })
            .collect(),
        png::BitDepth::Sixteen => (0..width * height)
            .map(|i| {
                let (row, col) = (i / width, i % width);
                let o = row * info.line_size + 2 * col;
                f32::from(u16::from_be_bytes([buf[o], buf[o + 1]])) / 65535.0
            })
            .collect(),
        other => return Err(format!("bit depth {other:?}")),
    };
    let bit_depth = if info.bit_depth == png::BitDepth::Eight {
        8
    } else {
        16
    };
    Ok(HeightmapImage {
        width,
        height,
        bit_depth,
        values,
    })
}

fn parse_shape(
    v: &Value,
    path: &str,
    size_m: [f64; 2],
    cx: &mut Cx,
) -> Result<Shape, ScenarioError> {
    let expected = "a shape: { rect = { min_m, max_m } }, { circle = { center_m, radius_m } } or { polygon = { points_m } }";
    let Value::Table(t) = v else {
        return Err(cx.err(path, format!("{expected}, {}", describe(v))));
    };
    let kinds: Vec<&String> = t.keys().collect();
    if kinds.len() != 1 {
        return Err(cx.err(
            path,
            format!("{expected} (exactly one kind), found keys {kinds:?}"),
        ));
    }
    let kind = kinds[0].as_str();
    let kind_path = join(path, kind);
    let Some(Value::Table(body)) = t.get(kind) else {
        return Err(cx.err(&kind_path, format!("a table of the {kind} shape's keys")));
    };
    let mut r = Reader::new(body, &kind_path);
    let shape = match kind {
        "rect" => {
            let min_m = as_point(
                r.required("min_m", cx, "the corner [x, y] of smallest x and y")?,
                &join(&kind_path, "min_m"),
                cx,
            )?;
            let max_m = as_point(
                r.required("max_m", cx, "the corner [x, y] of largest x and y")?,
                &join(&kind_path, "max_m"),
                cx,
            )?;
            if !(max_m[0] > min_m[0] && max_m[1] > min_m[1]) {
                return Err(cx.err(
                    &join(&kind_path, "max_m"),
                    format!(
                        "max_m greater than min_m in x and y, found min [{}, {}] max [{}, {}]",
                        min_m[0], min_m[1], max_m[0], max_m[1]
                    ),
                ));
            }
            Shape::Rect { min_m, max_m }
        }
        "circle" => {
            let center_m = as_point(
                r.required("center_m", cx, "the centre [x, y]")?,
                &join(&kind_path, "center_m"),
                cx,
            )?;
            let radius_path = join(&kind_path, "radius_m");
            let radius_m = as_number(
                r.required("radius_m", cx, "a radius > 0 (metres)")?,
                &radius_path,
                cx,
            )?;
            if radius_m <= 0.0 {
                return Err(cx.err(
                    &radius_path,
                    format!("a radius > 0 (metres), found {radius_m}"),
                ));
            }
            Shape::Circle { center_m, radius_m }
        }
        "polygon" => {
            let pts_path = join(&kind_path, "points_m");
            let pts_v = r.required(
                "points_m",
                cx,
                "an array of at least 3 points [[x, y], ...]",
            )?;
            let Value::Array(items) = pts_v else {
                return Err(cx.err(
                    &pts_path,
                    format!(
                        "an array of at least 3 points [[x, y], ...], {}",
                        describe(pts_v)
                    ),
                ));
            };
            if items.len() < 3 {
                return Err(cx.err(
                    &pts_path,
                    format!("a polygon of at least 3 points, found {}", items.len()),
                ));
            }
            let points_m = items
                .iter()
                .enumerate()
                .map(|(i, p)| as_point(p, &format!("{pts_path}[{i}]"), cx))
                .collect::<Result<Vec<_>, _>>()?;
            if !polygon_is_simple(&points_m) {
                return Err(cx.err(
                    &pts_path,
                    "a simple polygon (edges that do not cross or touch, non-zero area)",
                ));
            }
            Shape::Polygon { points_m }
        }
        other => {
            return Err(cx.err(
                path,
                format!("{expected}, found unknown shape kind {other:?}"),
            ));
        }
    };
    r.finish(cx);
    let (lo, hi) = shape.bounds();
    // A tolerance of a micrometre keeps shapes computed in decimal (0.1 + 0.2) from failing.
    const EPS: f64 = 1e-6;
    if lo[0] < -EPS || lo[1] < -EPS || hi[0] > size_m[0] + EPS || hi[1] > size_m[1] + EPS {
        return Err(cx.err(
            &kind_path,
            format!(
                "a shape inside the world [0, {}] x [0, {}], found bounds [{}, {}]..[{}, {}]",
                size_m[0], size_m[1], lo[0], lo[1], hi[0], hi[1]
            ),
        ));
    }
    Ok(shape)
}

fn parse_region(
    t: &Table,
    path: &str,
    ground: &GroundSpec,
    size_m: [f64; 2],
    cx: &mut Cx,
) -> Result<RegionSpec, ScenarioError> {
    let mut r = Reader::new(t, path);
    let name_path = join(path, "name");
    let name = as_str(
        r.required("name", cx, "a region name (string)")?,
        &name_path,
        cx,
        "a region name (string)",
    )?
    .to_string();
    if name.is_empty() {
        return Err(cx.err(&name_path, "a non-empty region name"));
    }
    let shape = parse_shape(
        r.required("shape", cx, "a shape (rect, circle or polygon)")?,
        &join(path, "shape"),
        size_m,
        cx,
    )?;
    let surface = as_surface(
        r.required("surface", cx, "a surface")?,
        &join(path, "surface"),
        cx,
    )?;
    let height_m = r.number("height_m", cx, 0.0)?;
    if surface == Surface::Obstacle && height_m < 0.0 {
        return Err(cx.err(
            &join(path, "height_m"),
            format!("an obstacle height >= 0, found {height_m}"),
        ));
    }
    let rock = surface == Surface::Rock;
    let stiffness_n_per_m = r.non_negative(
        "stiffness_n_per_m",
        cx,
        if rock {
            20000.0
        } else {
            ground.stiffness_n_per_m
        },
    )?;
    let roughness_m = r.non_negative("roughness_m", cx, if rock { 0.05 } else { 0.0 })?;
    let slope_gradient = match r.table("slope", cx)? {
        None => None,
        Some(st) => {
            let slope_path = join(path, "slope");
            let mut sr = Reader::new(st, &slope_path);
            let g = as_point(
                sr.required("gradient", cx, "a gradient [dz_dx, dz_dy]")?,
                &join(&slope_path, "gradient"),
                cx,
            )?;
            sr.finish(cx);
            Some(g)
        }
    };
    let canopy_given = r.table.contains_key("canopy_m");
    let depth_given = r.table.contains_key("depth_m");
    let canopy_m = r.non_negative("canopy_m", cx, 0.2)?;
    let depth_m = r.non_negative("depth_m", cx, 0.3)?;
    if canopy_given && surface != Surface::Plants {
        cx.warnings.push(format!(
            "{path}.canopy_m: only means something for plants, ignored for {}",
            surface.name()
        ));
    }
    if depth_given && surface != Surface::Water {
        cx.warnings.push(format!(
            "{path}.depth_m: only means something for water, ignored for {}",
            surface.name()
        ));
    }
    let color = r.color("color", cx)?.unwrap_or(surface.default_color());
    r.finish(cx);
    Ok(RegionSpec {
        name,
        shape,
        surface,
        height_m,
        stiffness_n_per_m,
        roughness_m,
        slope_gradient,
        canopy_m,
        depth_m,
        color,
    })
}

fn parse_sensors(t: &Table, cx: &mut Cx) -> Result<SensorSpec, ScenarioError> {
    let mut r = Reader::new(t, "sensors");
    let mut out = SensorSpec::default();
    if let Some(ct) = r.table("camera", cx)? {
        let d = CameraSpec::default();
        let mut c = Reader::new(ct, "sensors.camera");
        let pixels = |c: &mut Reader,
                      key: &'static str,
                      cx: &Cx,
                      default: u32|
         -> Result<u32, ScenarioError> {
            let v = c.number(key, cx, f64::from(default))?;
            if v.fract() != 0.0 || !(1.0..=4096.0).contains(&v) {
                return Err(cx.err(
                    &c.path_of(key),
                    format!("a whole number of pixels in 1..4096, found {v}"),
                ));
            }
            Ok(v as u32)
        };
        let fov = |c: &mut Reader,
                   key: &'static str,
                   cx: &Cx,
                   default_rad: f64|
         -> Result<f64, ScenarioError> {
            let v = c.number(key, cx, default_rad.to_degrees())?;
            if !(v > 0.0 && v < 179.0) {
                return Err(cx.err(
                    &c.path_of(key),
                    format!("a field of view in (0, 179) degrees, found {v}"),
                ));
            }
            Ok(v.to_radians())
        };
        out.camera = CameraSpec {
            width: pixels(&mut c, "width", cx, d.width)?,
            height: pixels(&mut c, "height", cx, d.height)?,
            hfov_rad: fov(&mut c, "hfov_deg", cx, d.hfov_rad)?,
            vfov_rad: fov(&mut c, "vfov_deg", cx, d.vfov_rad)?,
            rate_hz: c.positive("rate_hz", cx, d.rate_hz)?,
            mount_forward_m: c.number("mount_forward_m", cx, d.mount_forward_m)?,
            mount_height_m: c.positive("mount_height_m", cx, d.mount_height_m)?,
            pitch_down_rad: c
                .number("pitch_deg", cx, d.pitch_down_rad.to_degrees())?
                .to_radians(),
            min_depth_m: c.non_negative("min_depth_m", cx, d.min_depth_m)?,
            max_depth_m: c.positive("max_depth_m", cx, d.max_depth_m)?,
            depth_noise_per_m: c.non_negative("depth_noise_per_m", cx, d.depth_noise_per_m)?,
            color_noise: c.non_negative("color_noise", cx, d.color_noise)?,
            water_dropout: c.non_negative("water_dropout", cx, d.water_dropout)?,
        };
        if out.camera.water_dropout > 1.0 {
            return Err(cx.err("sensors.camera.water_dropout", "a fraction in 0..1"));
        }
        if out.camera.max_depth_m <= out.camera.min_depth_m {
            return Err(cx.err(
                "sensors.camera.max_depth_m",
                "a maximum depth greater than min_depth_m",
            ));
        }
        c.finish(cx);
    }
    if let Some(pt) = r.table("probe", cx)? {
        let d = ProbeSpec::default();
        let mut p = Reader::new(pt, "sensors.probe");
        out.probe = ProbeSpec {
            duration_s: p.positive("duration_s", cx, d.duration_s)?,
            sample_rate_hz: p.positive("sample_rate_hz", cx, d.sample_rate_hz)?,
            force_noise_n: p.non_negative("force_noise_n", cx, d.force_noise_n)?,
            max_force_n: p.positive("max_force_n", cx, d.max_force_n)?,
            push_m: p.non_negative("push_m", cx, d.push_m)?,
            max_below_surface_m: p.non_negative(
                "max_below_surface_m",
                cx,
                d.max_below_surface_m,
            )?,
            canopy_drag_n: p.non_negative("canopy_drag_n", cx, d.canopy_drag_n)?,
        };
        p.finish(cx);
    }
    if let Some(ot) = r.table("odometry", cx)? {
        let mut o = Reader::new(ot, "sensors.odometry");
        out.odometry = OdometrySpec {
            scale_error_std: o.non_negative("scale_error_std", cx, 0.0)?,
            heading_drift_rad_per_sqrt_m: o.non_negative(
                "heading_drift_rad_per_sqrt_m",
                cx,
                0.0,
            )?,
        };
        o.finish(cx);
    }
    r.finish(cx);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polygon_simplicity() {
        assert!(polygon_is_simple(&[
            [0.0, 0.0],
            [1.0, 0.0],
            [1.0, 1.0],
            [0.0, 1.0]
        ]));
        // A bow tie crosses itself.
        assert!(!polygon_is_simple(&[
            [0.0, 0.0],
            [1.0, 1.0],
            [1.0, 0.0],
            [0.0, 1.0]
        ]));
        // Collinear points have no area.
        assert!(!polygon_is_simple(&[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]));
    }

    #[test]
    fn polygon_contains_interior_and_border() {
        let tri = [[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]];
        assert!(polygon_contains(&tri, [1.0, 1.0]));
        assert!(polygon_contains(&tri, [2.0, 0.0]));
        assert!(!polygon_contains(&tri, [3.0, 3.0]));
    }
}
