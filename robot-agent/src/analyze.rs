//! `robot-agent analyze CLOUD.ply`: the perception pipeline, offline, on a point cloud file.
//!
//! A PLY point cloud (ASCII or binary little-endian; `x y z` as float or double, optional
//! `red green blue` as uchar) and an optional pose become the terrain layers: elevation with its
//! variance (the sensor model of method.md 1, the sensor at the pose's origin), slope and
//! roughness (the plane fit), semantic evidence from the colours (the colour-index segmenter),
//! and traversability (Algorithm 1 without probes). As in the live pipeline, points the
//! segmenter calls plants do not enter the elevation map (their depth is the canopy's).
//!
//! Pure: bytes and options in, a [`GridMap`] out; `main.rs` reads and writes the files.

use terrain::config::TerrainConfig;
use terrain::elevation::{ELEVATION, ElevationMapper};
use terrain::grid_map::{Geometry, GridMap, Position};
use terrain::semantics::{Label, PLANTS, SemanticFusion};
use terrain::slope::{ROUGHNESS, SLOPE, SlopeEstimator};

use crate::segmenter::{ColourIndexConfig, ColourIndexSegmenter};

/// The most cells along a side of the analysed map.
pub const MAX_SIDE_CELLS: usize = 4096;
/// The most points read from one file.
pub const MAX_POINTS: usize = 50_000_000;

/// A point cloud.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Cloud {
    pub points: Vec<[f32; 3]>,
    /// One colour per point, if the file has `red green blue`.
    pub colours: Option<Vec<[u8; 3]>>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PlyError {
    #[error("not a PLY file (it must start with \"ply\")")]
    NotPly,
    #[error("PLY header: {0}")]
    Header(String),
    #[error("PLY data: {0}")]
    Data(String),
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Format {
    Ascii,
    BinaryLe,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn read_le(self, b: &[u8]) -> f64 {
        match self {
            Scalar::I8 => f64::from(b[0] as i8),
            Scalar::U8 => f64::from(b[0]),
            Scalar::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Scalar::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Scalar::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::F64 => {
                let mut a = [0; 8];
                a.copy_from_slice(&b[..8]);
                f64::from_le_bytes(a)
            }
        }
    }
}

struct Element {
    name: String,
    count: usize,
    /// Scalar properties; a list property is refused (only before the vertices would it matter).
    properties: Vec<(String, Scalar)>,
    has_list: bool,
}

/// Reads the vertices of a PLY file.
pub fn parse_ply(bytes: &[u8]) -> Result<Cloud, PlyError> {
    if !bytes.starts_with(b"ply") {
        return Err(PlyError::NotPly);
    }
    let end = bytes
        .windows(10)
        .position(|w| w == b"end_header")
        .ok_or_else(|| PlyError::Header("no end_header line".into()))?;
    let header = std::str::from_utf8(&bytes[..end])
        .map_err(|_| PlyError::Header("header is not text".into()))?;
    // The data starts after the end_header line's newline.
    let mut data_at = end + 10;
    if bytes.get(data_at) == Some(&b'\r') {
        data_at += 1;
    }
    if bytes.get(data_at) == Some(&b'\n') {
        data_at += 1;
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    for line in header.lines().skip(1) {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, version] => {
                if *version != "1.0" {
                    return Err(PlyError::Header(format!("format version {version}")));
                }
                format = Some(match *f {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::BinaryLe,
                    other => {
                        return Err(PlyError::Header(format!(
                            "format {other} (ascii and binary_little_endian are read)"
                        )));
                    }
                });
            }
            ["element", name, count] => elements.push(Element {
                name: (*name).to_owned(),
                count: count
                    .parse()
                    .map_err(|_| PlyError::Header(format!("element {name} count {count:?}")))?,
                properties: Vec::new(),
                has_list: false,
            }),
            ["property", "list", ..] => {
                let e = elements
                    .last_mut()
                    .ok_or_else(|| PlyError::Header("property before any element".into()))?;
                e.has_list = true;
            }
            ["property", ty, name] => {
                let e = elements
                    .last_mut()
                    .ok_or_else(|| PlyError::Header("property before any element".into()))?;
                let scalar = Scalar::parse(ty)
                    .ok_or_else(|| PlyError::Header(format!("property type {ty:?}")))?;
                e.properties.push(((*name).to_owned(), scalar));
            }
            _ => return Err(PlyError::Header(format!("unexpected line {line:?}"))),
        }
    }
    let format = format.ok_or_else(|| PlyError::Header("no format line".into()))?;
    let vertex_index = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| PlyError::Header("no vertex element".into()))?;
    // Elements before the vertices are skipped; that needs their size.
    let mut skip_rows = 0usize;
    let mut skip_bytes = 0usize;
    for e in &elements[..vertex_index] {
        if e.has_list {
            return Err(PlyError::Header(format!(
                "element {} with a list property comes before the vertices",
                e.name
            )));
        }
        skip_rows += e.count;
        skip_bytes += e.count * e.properties.iter().map(|(_, s)| s.size()).sum::<usize>();
    }
    let vertex = &elements[vertex_index];
    if vertex.has_list {
        return Err(PlyError::Header(
            "the vertex element has a list property".into(),
        ));
    }
    if vertex.count > MAX_POINTS {
        return Err(PlyError::Header(format!(
            "{} vertices, at most {MAX_POINTS} are read",
            vertex.count
        )));
    }
    let find = |name: &str| vertex.properties.iter().position(|(n, _)| n == name);
    let (Some(ix), Some(iy), Some(iz)) = (find("x"), find("y"), find("z")) else {
        return Err(PlyError::Header(
            "the vertex element needs x, y and z".into(),
        ));
    };
    let colour = match (find("red"), find("green"), find("blue")) {
        (Some(r), Some(g), Some(b)) => Some([r, g, b]),
        _ => None,
    };
    let n = vertex.count;
    let mut cloud = Cloud {
        points: Vec::with_capacity(n),
        colours: colour.map(|_| Vec::with_capacity(n)),
    };
    let props = vertex.properties.len();
    let mut row = vec![0.0f64; props];
    let push = |row: &[f64], cloud: &mut Cloud| {
        cloud
            .points
            .push([row[ix] as f32, row[iy] as f32, row[iz] as f32]);
        if let (Some([r, g, b]), Some(c)) = (colour, cloud.colours.as_mut()) {
            let byte = |v: f64| v.clamp(0.0, 255.0) as u8;
            c.push([byte(row[r]), byte(row[g]), byte(row[b])]);
        }
    };
    match format {
        Format::Ascii => {
            let text = std::str::from_utf8(&bytes[data_at..])
                .map_err(|_| PlyError::Data("ASCII data is not text".into()))?;
            let mut lines = text
                .lines()
                .filter(|l| !l.trim().is_empty())
                .skip(skip_rows);
            for k in 0..n {
                let line = lines
                    .next()
                    .ok_or_else(|| PlyError::Data(format!("{n} vertices declared, {k} found")))?;
                let mut words = line.split_whitespace();
                for (p, slot) in row.iter_mut().enumerate() {
                    let word = words.next().ok_or_else(|| {
                        PlyError::Data(format!("vertex {k}: {} values, {props} declared", p))
                    })?;
                    *slot = word
                        .parse()
                        .map_err(|_| PlyError::Data(format!("vertex {k}: {word:?}")))?;
                }
                push(&row, &mut cloud);
            }
        }
        Format::BinaryLe => {
            let stride: usize = vertex.properties.iter().map(|(_, s)| s.size()).sum();
            let start = data_at + skip_bytes;
            let body = bytes.get(start..start + n * stride).ok_or_else(|| {
                PlyError::Data(format!(
                    "{n} vertices of {stride} bytes declared, the file is too short"
                ))
            })?;
            for chunk in body.chunks_exact(stride) {
                let mut at = 0;
                for (slot, (_, scalar)) in row.iter_mut().zip(&vertex.properties) {
                    *slot = scalar.read_le(&chunk[at..]);
                    at += scalar.size();
                }
                push(&row, &mut cloud);
            }
        }
    }
    Ok(cloud)
}

/// The pose of the cloud's frame (the sensor) in the world.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pose {
    pub xyz_m: [f64; 3],
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
}

impl Pose {
    /// `X,Y,Z` or `X,Y,Z,YAW` or `X,Y,Z,ROLL,PITCH,YAW` (metres, degrees).
    pub fn parse(text: &str) -> Result<Pose, String> {
        let v: Vec<f64> = text
            .split(',')
            .map(|s| {
                s.trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| format!("{s:?} is not a finite number"))
            })
            .collect::<Result<_, _>>()?;
        let deg = f64::to_radians;
        match v.as_slice() {
            [x, y, z] => Ok(Pose {
                xyz_m: [*x, *y, *z],
                ..Pose::default()
            }),
            [x, y, z, yaw] => Ok(Pose {
                xyz_m: [*x, *y, *z],
                yaw_rad: deg(*yaw),
                ..Pose::default()
            }),
            [x, y, z, roll, pitch, yaw] => Ok(Pose {
                xyz_m: [*x, *y, *z],
                roll_rad: deg(*roll),
                pitch_rad: deg(*pitch),
                yaw_rad: deg(*yaw),
            }),
            _ => Err(format!(
                "expected X,Y,Z or X,Y,Z,YAW or X,Y,Z,ROLL,PITCH,YAW (metres, degrees), got {text:?}"
            )),
        }
    }

    /// `R = Rz(yaw) Ry(pitch) Rx(roll)`, row-major.
    fn rotation(&self) -> [[f64; 3]; 3] {
        let (sr, cr) = self.roll_rad.sin_cos();
        let (sp, cp) = self.pitch_rad.sin_cos();
        let (sy, cy) = self.yaw_rad.sin_cos();
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    }
}

#[derive(Clone, Debug)]
pub struct AnalyzeOptions {
    pub resolution_m: f64,
    pub pose: Pose,
    pub terrain: TerrainConfig,
    pub colours: ColourIndexConfig,
}

impl Default for AnalyzeOptions {
    fn default() -> Self {
        let mut terrain = TerrainConfig::default();
        // A file's points come from anywhere: no range gate (the variance still grows with
        // range).
        terrain.elevation.min_range_m = 0.0;
        terrain.elevation.max_range_m = 1.0e4;
        Self {
            resolution_m: 0.05,
            pose: Pose::default(),
            terrain,
            colours: ColourIndexConfig::default(),
        }
    }
}

/// What the analysis did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct AnalyzeStats {
    pub points: usize,
    pub points_used: usize,
    pub plants_points: usize,
    pub water_points: usize,
    pub width: usize,
    pub height: usize,
    pub known_cells: usize,
}

/// Runs the pipeline; the map covers the points' bounding box.
pub fn analyze(cloud: &Cloud, options: &AnalyzeOptions) -> anyhow::Result<(GridMap, AnalyzeStats)> {
    options.terrain.validate()?;
    let r = options.resolution_m;
    if !(r.is_finite() && r > 0.0) {
        anyhow::bail!("the resolution must be a positive number of metres, got {r}");
    }
    let rot = options.pose.rotation();
    let t = options.pose.xyz_m;
    let world: Vec<[f32; 3]> = cloud
        .points
        .iter()
        .map(|p| {
            let p = [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])];
            let mut w = [0f32; 3];
            for (i, out) in w.iter_mut().enumerate() {
                *out = (rot[i][0] * p[0] + rot[i][1] * p[1] + rot[i][2] * p[2] + t[i]) as f32;
            }
            w
        })
        .collect();
    let finite = world.iter().filter(|p| p.iter().all(|v| v.is_finite()));
    let (mut min, mut max) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    let mut count = 0;
    for p in finite {
        count += 1;
        for k in 0..2 {
            min[k] = min[k].min(f64::from(p[k]));
            max[k] = max[k].max(f64::from(p[k]));
        }
    }
    if count == 0 {
        anyhow::bail!("the cloud has no finite points");
    }
    let width = ((max[0] - min[0]) / r).floor() as usize + 1;
    let height = ((max[1] - min[1]) / r).floor() as usize + 1;
    if width > MAX_SIDE_CELLS || height > MAX_SIDE_CELLS {
        anyhow::bail!(
            "the cloud spans {:.1} x {:.1} m: {width} x {height} cells at {r} m, at most \
             {MAX_SIDE_CELLS} a side; choose a coarser --resolution",
            max[0] - min[0],
            max[1] - min[1]
        );
    }
    let geometry = Geometry::new(
        r,
        width + 1,
        height + 1,
        Position::new(min[0] - 0.5 * r, min[1] - 0.5 * r),
    )?;
    let mut map = GridMap::new(geometry, &[])?;
    ElevationMapper::layers(&mut map);
    SemanticFusion::layers(&mut map);

    let mut stats = AnalyzeStats {
        points: cloud.points.len(),
        width: geometry.width,
        height: geometry.height,
        ..AnalyzeStats::default()
    };
    let segmenter = ColourIndexSegmenter::new(options.colours.clone());
    let mut ground = Vec::with_capacity(world.len());
    let mut labelled = Vec::new();
    for (k, p) in world.iter().enumerate() {
        let label = cloud
            .colours
            .as_ref()
            .map_or(Label::Other, |c| segmenter.label(c[k]));
        match label {
            Label::Plants => stats.plants_points += 1,
            Label::Water => stats.water_points += 1,
            Label::Other => {}
        }
        if cloud.colours.is_some() {
            labelled.push(([p[0], p[1]], label));
        }
        if label != Label::Plants {
            ground.push(*p);
        }
    }
    let mut elevation = ElevationMapper::new(options.terrain.elevation.clone());
    let integrated = elevation.integrate(&mut map, t, &ground);
    stats.points_used = ground.len() - integrated.invalid;
    if !labelled.is_empty() {
        SemanticFusion::new(options.terrain.semantics.clone()).integrate(&mut map, &labelled);
    }
    // Slope and roughness, canopy cells masked as in the live pipeline.
    let (w, h) = (map.width(), map.height());
    let mut heights = map.to_row_major(map.require_layer(ELEVATION)?);
    let mut canopy = vec![false; w * h];
    if let Some(plants) = map.layer_id(PLANTS) {
        let threshold = crate::perception::PerceptionConfig::default().canopy_mask_probability;
        crate::perception::mask_canopy(
            &mut heights,
            &map.to_row_major(plants),
            threshold,
            &mut canopy,
        );
    }
    options
        .terrain
        .step
        .update_map(&mut map, &heights, &canopy)?;
    stats.known_cells = heights.iter().filter(|v| !v.is_nan()).count();
    let mut slope = vec![f32::NAN; w * h];
    let mut roughness = vec![f32::NAN; w * h];
    SlopeEstimator::new(options.terrain.slope.clone()).compute(
        &heights,
        w,
        h,
        r,
        &mut slope,
        &mut roughness,
    );
    let slope_id = map.ensure_layer(SLOPE);
    let rough_id = map.ensure_layer(ROUGHNESS);
    map.write_row_major(slope_id, &slope)?;
    map.write_row_major(rough_id, &roughness)?;
    options
        .terrain
        .traversability
        .update_map(&mut map, options.terrain.semantics.known_probability)?;
    Ok((map, stats))
}

/// A preview image (RGBA, north up): traversability in the paper's colours, other layers in
/// grey from their minimum (black) to their maximum (white); unknown cells transparent.
pub fn preview_rgba(layer: &str, values: &[f32], width: usize, height: usize) -> Vec<u8> {
    let (lo, hi) = values
        .iter()
        .filter(|v| v.is_finite())
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let span = (hi - lo).max(1e-12);
    let mut out = Vec::with_capacity(width * height * 4);
    for y in (0..height).rev() {
        for &v in &values[y * width..(y + 1) * width] {
            if !v.is_finite() {
                out.extend_from_slice(&[0, 0, 0, 0]);
            } else if layer == terrain::traversability::TRAVERSABILITY {
                let [r, g, b] = terrain::traversability::Band::rgb_of(v);
                out.extend_from_slice(&[r, g, b, 255]);
            } else {
                let g = (((v - lo) / span) * 255.0).round() as u8;
                out.extend_from_slice(&[g, g, g, 255]);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plane tilted `deg` about the y axis (rising along x), `size_m` square and centred
    /// 1.5 m below the cloud's origin (the sensor), sampled every `step` metres.
    fn tilted_plane(deg: f64, size_m: f64, step: f64) -> Vec<[f32; 3]> {
        let n = (size_m / step) as usize;
        let tan = deg.to_radians().tan();
        let mut points = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let (x, y) = (
                    i as f64 * step - size_m / 2.0,
                    j as f64 * step - size_m / 2.0,
                );
                points.push([x as f32, y as f32, (x * tan - 1.5) as f32]);
            }
        }
        points
    }

    fn ascii_ply(points: &[[f32; 3]], colour: Option<[u8; 3]>) -> Vec<u8> {
        let mut s = format!(
            "ply\nformat ascii 1.0\ncomment synthetic\nelement vertex {}\nproperty float x\n\
             property float y\nproperty float z\n",
            points.len()
        );
        if colour.is_some() {
            s.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
        }
        s.push_str("element face 0\nproperty list uchar int vertex_indices\nend_header\n");
        for p in points {
            s.push_str(&format!("{} {} {}", p[0], p[1], p[2]));
            if let Some([r, g, b]) = colour {
                s.push_str(&format!(" {r} {g} {b}"));
            }
            s.push('\n');
        }
        s.into_bytes()
    }

    fn binary_ply(points: &[[f32; 3]]) -> Vec<u8> {
        let mut out = format!(
            "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty double x\n\
             property double y\nproperty double z\nproperty uchar intensity\nend_header\n",
            points.len()
        )
        .into_bytes();
        for p in points {
            for v in p {
                out.extend_from_slice(&f64::from(*v).to_le_bytes());
            }
            out.push(7);
        }
        out
    }

    fn interior_slope_deg(map: &GridMap) -> Vec<f64> {
        let id = map.layer_id(SLOPE).unwrap();
        let values = map.to_row_major(id);
        let (w, h) = (map.width(), map.height());
        let mut out = Vec::new();
        for y in h / 4..3 * h / 4 {
            for x in w / 4..3 * w / 4 {
                let v = values[y * w + x];
                if v.is_finite() {
                    out.push(f64::from(v).to_degrees());
                }
            }
        }
        out
    }

    #[test]
    fn ascii_and_binary_clouds_of_a_tilted_plane_give_its_slope() {
        // 1 cm apart: every 5 cm cell holds 5 x 5 points (with a spacing that does not divide
        // the cell, cells alternately hold 2 and 3 columns and the fitted slope wobbles by
        // about 0.7 degrees about the true 20).
        let points = tilted_plane(20.0, 3.0, 0.01);
        for bytes in [ascii_ply(&points, None), binary_ply(&points)] {
            let cloud = parse_ply(&bytes).unwrap();
            assert_eq!(cloud.points.len(), points.len());
            assert!((cloud.points[17][2] - points[17][2]).abs() < 1e-5);
            let options = AnalyzeOptions {
                pose: Pose {
                    xyz_m: [10.0, -5.0, 1.5],
                    ..Pose::default()
                },
                ..AnalyzeOptions::default()
            };
            // The pose moves the points; a plane stays a plane of the same slope.
            let (map, stats) = analyze(&cloud, &options).unwrap();
            assert!(stats.known_cells > 3000, "{stats:?}");
            let slopes = interior_slope_deg(&map);
            assert!(slopes.len() > 500);
            let mean = slopes.iter().sum::<f64>() / slopes.len() as f64;
            let worst = slopes.iter().fold(0.0f64, |a, s| a.max((s - 20.0).abs()));
            assert!(
                (mean - 20.0).abs() < 0.1 && worst <= 0.5,
                "mean {mean}, worst {worst}"
            );
            for s in &slopes {
                assert!((s - 20.0).abs() <= 0.5, "slope {s} deg");
            }
        }
    }

    #[test]
    fn a_yawed_pose_turns_the_cloud_and_pitch_tilts_it() {
        // A flat cloud pitched by 10 degrees is a 10-degree slope.
        let cloud = Cloud {
            points: tilted_plane(0.0, 3.0, 0.02),
            colours: None,
        };
        let options = AnalyzeOptions {
            pose: Pose::parse("0,0,1.5,0,10,30").unwrap(),
            ..AnalyzeOptions::default()
        };
        let (map, _) = analyze(&cloud, &options).unwrap();
        for s in interior_slope_deg(&map) {
            assert!((s - 10.0).abs() <= 0.5, "slope {s} deg");
        }
        assert!(Pose::parse("1,2").is_err());
        assert!(Pose::parse("1,2,x").is_err());
    }

    #[test]
    fn green_points_are_plants_and_stay_out_of_the_elevation() {
        let points = tilted_plane(0.0, 2.0, 0.02);
        let cloud = parse_ply(&ascii_ply(&points, Some([62, 138, 48]))).unwrap();
        let (map, stats) = analyze(&cloud, &AnalyzeOptions::default()).unwrap();
        assert_eq!(stats.plants_points, points.len());
        assert_eq!(stats.points_used, 0);
        let plants = map.to_row_major(map.layer_id(PLANTS).unwrap());
        assert!(plants.iter().filter(|v| **v > 0.5).count() > 1000);
    }

    #[test]
    fn bad_files_are_refused_with_the_reason() {
        assert_eq!(parse_ply(b"hello"), Err(PlyError::NotPly));
        let err = parse_ply(b"ply\nformat binary_big_endian 1.0\nend_header\n").unwrap_err();
        assert!(err.to_string().contains("binary_big_endian"), "{err}");
        let err = parse_ply(
            b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n\
              property float z\nend_header\n1 2 3\n",
        )
        .unwrap_err();
        assert!(
            err.to_string().contains("2 vertices declared, 1 found"),
            "{err}"
        );
        let err = parse_ply(
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
        )
        .unwrap_err();
        assert!(err.to_string().contains("x, y and z"), "{err}");
        let mut short = binary_ply(&tilted_plane(0.0, 0.2, 0.02));
        short.truncate(short.len() - 3);
        assert!(matches!(parse_ply(&short), Err(PlyError::Data(_))));
    }
}
