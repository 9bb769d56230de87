#![doc = include_str!("../docs/map-format.md")]
//!
//! [`Validate`]: crate::validate::Validate

use std::collections::HashSet;
use std::io::{Read, Write};

use flate2::Compression;
use flate2::bufread::ZlibDecoder;
use flate2::write::ZlibEncoder;

use crate::PROTOCOL_VERSION;
use crate::codec::DecodeError;
use crate::validate::{self, MAX_NAME_LEN, Validate, ValidationError};

/// The first four bytes of every encoded map.
pub const MAP_MAGIC: [u8; 4] = *b"TPMP";
/// The length of the uncompressed header.
pub const MAP_HEADER_LEN: usize = 96;
/// The most cells along either side.
pub const MAX_MAP_SIDE: u32 = 4096;
/// The most layers in one map.
pub const MAX_LAYERS: usize = 32;
/// The most values (cells times layers) in one map: 256 MiB of `f32`. This bounds what a hostile
/// sender can make a reader allocate; a larger global map travels as several windows.
pub const MAX_MAP_VALUES: u64 = 1 << 26;

/// The zlib level: a fixed level keeps the golden bytes stable; 6 is zlib's own default.
const ZLIB_LEVEL: u32 = 6;
/// Flag bit 0: the capture pose fields hold a pose.
const FLAG_CAPTURE_POSE: u16 = 1;
/// Bytes of a layer's header after its name.
const LAYER_HEADER_LEN: usize = 22;

/// A grid map: a robot's local map, or a rectangular window of the global map.
///
/// Cell `(x, y)` has its lower-left corner at
/// `(origin_x_m + x * resolution_m, origin_y_m + y * resolution_m)`; every layer's `values` is
/// row-major, `index = y * width + x`, row 0 at the lowest y. NaN is unknown.
#[derive(Debug, Clone, PartialEq)]
// No serde derive, on purpose: JSON has no NaN, and NaN (unknown) is most of a young map. The
// binary format is the only encoding, and browsers read it too (`DecompressionStream("deflate")`
// inflates zlib).
pub struct LocalMap {
    /// Increases by one per map published; `PathUpdate::map_seq` refers to it.
    pub seq: u64,
    pub stamp_s: f64,
    /// Where the robot stood when it made the map, if the sender says.
    pub capture_pose: Option<CapturePose>,
    /// Side of a square cell.
    pub resolution_m: f64,
    pub origin_x_m: f64,
    pub origin_y_m: f64,
    pub width: u32,
    pub height: u32,
    pub layers: Vec<MapLayer>,
}

/// The robot's pose when it captured a map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CapturePose {
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub heading_rad: f64,
}

/// One named layer of a map.
#[derive(Debug, Clone, PartialEq)]
pub struct MapLayer {
    /// 1 to 64 bytes of `a-z A-Z 0-9 _ - . /`; unique within the map. See [`layer_names`].
    pub name: String,
    /// The precision with which the layer travels.
    pub quantisation: Quantisation,
    /// `width * height` values, row-major; NaN is unknown, infinities are not allowed.
    pub values: Vec<f32>,
}

/// How precisely a layer's values travel. The encoder picks the storage (8, 16 or 32 bits) that
/// holds the layer's range at this precision.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Quantisation {
    /// Exact `f32`s.
    Raw,
    /// A whole number of `step`s: within `step / 2` of the original.
    Linear { step: f32 },
    /// For non-negative values that span decades (variances): within a factor `1 + rel_error`
    /// of the original; zero stays exactly zero.
    Log { rel_error: f32 },
}

impl Quantisation {
    /// Heights: 1 mm.
    pub const ELEVATION: Quantisation = Quantisation::Linear { step: 0.001 };
    /// Scores and probabilities in `[0, 1]` (traversability, collapsibility, class evidence):
    /// 1/1000.
    pub const UNIT_INTERVAL: Quantisation = Quantisation::Linear { step: 0.001 };
    /// Variances: 1 % relative error.
    pub const VARIANCE: Quantisation = Quantisation::Log { rel_error: 0.01 };

    fn kind_byte(self) -> u8 {
        match self {
            Quantisation::Raw => 0,
            Quantisation::Linear { .. } => 1,
            Quantisation::Log { .. } => 2,
        }
    }

    fn parameter(self) -> f32 {
        match self {
            Quantisation::Raw => 0.0,
            Quantisation::Linear { step } => step,
            Quantisation::Log { rel_error } => rel_error,
        }
    }
}

/// Names of the layers that terraprobe's crates exchange, so that the robot and the base agree.
/// Other names are allowed.
pub mod layer_names {
    pub const ELEVATION: &str = "elevation";
    pub const ELEVATION_VARIANCE: &str = "elevation_variance";
    pub const TRAVERSABILITY: &str = "traversability";
    pub const TRAVERSABILITY_VARIANCE: &str = "traversability_variance";
    pub const COLLAPSIBILITY: &str = "collapsibility";
    pub const COLLAPSIBILITY_VARIANCE: &str = "collapsibility_variance";
    pub const SEMANTIC_PLANTS: &str = "semantic_plants";
    pub const SEMANTIC_WATER: &str = "semantic_water";
    pub const SEMANTIC_VARIANCE: &str = "semantic_variance";
}

impl LocalMap {
    /// Cells per layer.
    pub fn cell_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The layer called `name`.
    pub fn layer(&self, name: &str) -> Option<&MapLayer> {
        self.layers.iter().find(|layer| layer.name == name)
    }

    /// The index of cell `(x, y)` in every layer's `values`, if it is inside the map.
    pub fn index(&self, x: u32, y: u32) -> Option<usize> {
        (x < self.width && y < self.height).then(|| y as usize * self.width as usize + x as usize)
    }

    /// The world position of the centre of cell `(x, y)`, in metres.
    pub fn cell_center_m(&self, x: u32, y: u32) -> [f64; 2] {
        [
            self.origin_x_m + (f64::from(x) + 0.5) * self.resolution_m,
            self.origin_y_m + (f64::from(y) + 0.5) * self.resolution_m,
        ]
    }
}

impl Validate for LocalMap {
    fn validate(&self) -> Result<(), ValidationError> {
        validate::stamp("stamp_s", self.stamp_s)?;
        if let Some(pose) = &self.capture_pose {
            validate::coord("capture_pose.x_m", pose.x_m)?;
            validate::coord("capture_pose.y_m", pose.y_m)?;
            validate::coord("capture_pose.z_m", pose.z_m)?;
            validate::angle("capture_pose.heading_rad", pose.heading_rad)?;
        }
        validate::positive("resolution_m", self.resolution_m, 1000.0)?;
        validate::coord("origin_x_m", self.origin_x_m)?;
        validate::coord("origin_y_m", self.origin_y_m)?;
        let side = f64::from(MAX_MAP_SIDE);
        validate::in_range("width", f64::from(self.width), 1.0, side)?;
        validate::in_range("height", f64::from(self.height), 1.0, side)?;
        validate::max_len("layers", self.layers.len(), MAX_LAYERS)?;
        let values = self.cell_count() as u64 * self.layers.len() as u64;
        if values > MAX_MAP_VALUES {
            return Err(ValidationError::invalid(
                "layers",
                format!("{values} values in all, at most {MAX_MAP_VALUES} allowed"),
            ));
        }
        let mut names = HashSet::new();
        for (i, layer) in self.layers.iter().enumerate() {
            layer.validate_in(self.cell_count(), i)?;
            if !names.insert(layer.name.as_str()) {
                return Err(ValidationError::invalid(
                    format!("layers[{i}].name"),
                    format!("{:?} appears twice", layer.name),
                ));
            }
        }
        Ok(())
    }
}

impl MapLayer {
    fn validate_in(&self, cells: usize, i: usize) -> Result<(), ValidationError> {
        let field = |f: &str| format!("layers[{i}].{f}");
        if let Err(reason) = check_layer_name(&self.name) {
            return Err(ValidationError::invalid(field("name"), reason));
        }
        match self.quantisation {
            Quantisation::Raw => {}
            Quantisation::Linear { step } => {
                validate::in_range(field("quantisation.step"), f64::from(step), 1e-9, 1e9)?;
            }
            Quantisation::Log { rel_error } => {
                validate::in_range(
                    field("quantisation.rel_error"),
                    f64::from(rel_error),
                    1e-6,
                    1.0,
                )?;
            }
        }
        if self.values.len() != cells {
            return Err(ValidationError::WrongLength {
                field: field("values").into(),
                len: self.values.len(),
                expected: cells,
            });
        }
        let log = matches!(self.quantisation, Quantisation::Log { .. });
        let bad = self
            .values
            .iter()
            .position(|v| v.is_infinite() || (log && *v < 0.0));
        if let Some(j) = bad {
            let reason = if log {
                "is infinite or negative in a log layer"
            } else {
                "is infinite"
            };
            return Err(ValidationError::invalid(
                format!("layers[{i}].values[{j}]"),
                reason,
            ));
        }
        Ok(())
    }
}

fn check_layer_name(name: &str) -> Result<(), &'static str> {
    if name.is_empty() {
        return Err("is empty");
    }
    if name.len() > MAX_NAME_LEN {
        return Err("is longer than 64 bytes");
    }
    if !name
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"_-./".contains(&b))
    {
        return Err("may contain only a-z A-Z 0-9 _ - . /");
    }
    Ok(())
}

/// Why bytes are not a map in the binary format. Each variant says what was wrong where.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MapFormatError {
    #[error("truncated: {what} needs {need} bytes, {have} left")]
    Truncated {
        what: &'static str,
        need: usize,
        have: usize,
    },
    #[error("bad magic {found:?}, expected \"TPMP\"")]
    BadMagic { found: [u8; 4] },
    #[error("unknown flags {flags:#06x}")]
    UnknownFlags { flags: u16 },
    #[error("reserved header field is {found}, expected 0")]
    Reserved { found: u16 },
    #[error("{width} x {height} cells, each side must be 1..={MAX_MAP_SIDE}")]
    Dimensions { width: u32, height: u32 },
    #[error("{count} layers, at most {MAX_LAYERS} allowed")]
    TooManyLayers { count: u16 },
    #[error("{values} values in all, at most {MAX_MAP_VALUES} allowed")]
    TooManyValues { values: u64 },
    #[error("payload_len {declared} cannot hold these layers (possible: {min}..={max})")]
    PayloadLength { declared: u64, min: u64, max: u64 },
    #[error("payload does not inflate: {0}")]
    Zlib(#[source] std::io::Error),
    #[error("payload inflates to more than the declared {declared} bytes")]
    PayloadTooLong { declared: usize },
    #[error("payload inflates to {actual} bytes, {declared} declared")]
    PayloadTooShort { declared: usize, actual: usize },
    #[error("{count} bytes follow the zlib stream")]
    TrailingBytes { count: usize },
    #[error("{count} payload bytes follow the last layer")]
    TrailingPayload { count: usize },
    #[error("layer {index}: name {reason}")]
    LayerName { index: usize, reason: &'static str },
    #[error("layer {index}: unknown quantisation kind {kind}")]
    UnknownQuantisation { index: usize, kind: u8 },
    #[error("layer {index}: unknown storage {storage}")]
    UnknownStorage { index: usize, storage: u8 },
    #[error("layer {index}: a raw layer must be stored as f32")]
    RawNotF32 { index: usize },
    #[error("layer {index}: offset {offset} and scale {scale} must be finite, scale positive")]
    BadScale {
        index: usize,
        offset: f64,
        scale: f64,
    },
}

/// How a layer's values are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Storage {
    F32,
    U8,
    U16,
    U32,
}

impl Storage {
    fn from_byte(byte: u8) -> Option<Storage> {
        match byte {
            0 => Some(Storage::F32),
            1 => Some(Storage::U8),
            2 => Some(Storage::U16),
            3 => Some(Storage::U32),
            _ => None,
        }
    }

    fn byte(self) -> u8 {
        match self {
            Storage::F32 => 0,
            Storage::U8 => 1,
            Storage::U16 => 2,
            Storage::U32 => 3,
        }
    }

    fn size(self) -> usize {
        match self {
            Storage::U8 => 1,
            Storage::U16 => 2,
            Storage::F32 | Storage::U32 => 4,
        }
    }

    /// The stored integer that means "unknown"; every smaller one is a value.
    fn sentinel(self) -> u32 {
        match self {
            Storage::U8 => u32::from(u8::MAX),
            Storage::U16 => u32::from(u16::MAX),
            Storage::F32 | Storage::U32 => u32::MAX,
        }
    }

    /// The smallest integer storage whose values (below the sentinel) reach `max_q`.
    fn smallest_for(max_q: f64) -> Option<Storage> {
        [Storage::U8, Storage::U16, Storage::U32]
            .into_iter()
            .find(|s| max_q < f64::from(s.sentinel()))
    }
}

/// A layer ready to write: how it is stored and the affine (or log-affine) map back to values.
struct LayerPlan {
    storage: Storage,
    offset: f64,
    scale: f64,
}

/// Chooses offset, scale and the smallest storage for `layer`. Falls back to `f32` when the
/// values do not fit the quantisation (an infinity, a negative value in a log layer, a range too
/// wide for `u32`): the encoder never fails, and an invalid map is rejected by the receiver.
fn plan_layer(layer: &MapLayer) -> LayerPlan {
    let raw = LayerPlan {
        storage: Storage::F32,
        offset: 0.0,
        scale: 0.0,
    };
    let (scale, log) = match layer.quantisation {
        Quantisation::Raw => return raw,
        Quantisation::Linear { step } => (f64::from(step), false),
        Quantisation::Log { rel_error } => (2.0 * f64::from(rel_error).ln_1p(), true),
    };
    if !(scale.is_finite() && scale > 0.0) {
        return raw;
    }
    let mut min = f64::INFINITY;
    let mut max = f64::NEG_INFINITY;
    for &v in &layer.values {
        let v = f64::from(v);
        if v.is_infinite() || (log && v < 0.0) {
            return raw;
        }
        // In a log layer, zero has its own code and does not count towards the range.
        if v.is_nan() || (log && v == 0.0) {
            continue;
        }
        let v = if log { v.ln() } else { v };
        min = min.min(v);
        max = max.max(v);
    }
    if min > max {
        // Nothing but unknowns (and zeros): any storage will do; take the smallest.
        return LayerPlan {
            storage: Storage::U8,
            offset: 0.0,
            scale,
        };
    }
    // The offset is a whole number of steps, so that a value on the step grid (0, 0.5, 1) is
    // stored as exactly that grid point, whatever the rest of the layer holds.
    let offset = (min / scale).floor() * scale;
    let max_q = ((max - offset) / scale).round() + if log { 1.0 } else { 0.0 };
    match Storage::smallest_for(max_q) {
        Some(storage) if offset.is_finite() => LayerPlan {
            storage,
            offset,
            scale,
        },
        _ => raw,
    }
}

/// The stored integer for `v` under `plan` (`v` is not NaN, and fits the plan).
fn quantise(v: f32, plan: &LayerPlan, log: bool) -> u32 {
    let max_value = f64::from(plan.storage.sentinel() - 1);
    let q = if log {
        if v == 0.0 {
            return 0;
        }
        ((f64::from(v).ln() - plan.offset) / plan.scale).round() + 1.0
    } else {
        ((f64::from(v) - plan.offset) / plan.scale).round()
    };
    // The clamp only absorbs rounding at the ends of the range; `as` is then exact.
    q.clamp(if log { 1.0 } else { 0.0 }, max_value) as u32
}

/// Encodes `map` in the binary format. Use [`crate::codec::encode`].
pub(crate) fn encode_map(map: &LocalMap) -> Vec<u8> {
    let mut payload = Vec::new();
    for layer in &map.layers {
        let plan = plan_layer(layer);
        let log = matches!(layer.quantisation, Quantisation::Log { .. });
        // A name that does not fit in a byte is invalid anyway; cut it rather than panic, and
        // the receiver's validation names the problem.
        let name = &layer.name.as_bytes()[..layer.name.len().min(usize::from(u8::MAX))];
        payload.push(name.len() as u8);
        payload.extend_from_slice(name);
        payload.push(layer.quantisation.kind_byte());
        payload.push(plan.storage.byte());
        payload.extend_from_slice(&layer.quantisation.parameter().to_le_bytes());
        payload.extend_from_slice(&plan.offset.to_le_bytes());
        payload.extend_from_slice(&plan.scale.to_le_bytes());
        payload.reserve(layer.values.len() * plan.storage.size());
        for &v in &layer.values {
            let q = if v.is_nan() {
                plan.storage.sentinel()
            } else {
                quantise(v, &plan, log)
            };
            match plan.storage {
                Storage::F32 => payload.extend_from_slice(&v.to_le_bytes()),
                Storage::U8 => payload.push(q as u8),
                Storage::U16 => payload.extend_from_slice(&(q as u16).to_le_bytes()),
                Storage::U32 => payload.extend_from_slice(&q.to_le_bytes()),
            }
        }
    }

    let pose = map.capture_pose.unwrap_or(CapturePose {
        x_m: 0.0,
        y_m: 0.0,
        z_m: 0.0,
        heading_rad: 0.0,
    });
    let flags = if map.capture_pose.is_some() {
        FLAG_CAPTURE_POSE
    } else {
        0
    };
    let mut out = Vec::with_capacity(MAP_HEADER_LEN + payload.len() / 4);
    out.extend_from_slice(&MAP_MAGIC);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    out.extend_from_slice(&flags.to_le_bytes());
    out.extend_from_slice(&map.seq.to_le_bytes());
    for v in [
        map.stamp_s,
        map.resolution_m,
        map.origin_x_m,
        map.origin_y_m,
    ] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&map.width.to_le_bytes());
    out.extend_from_slice(&map.height.to_le_bytes());
    for v in [pose.x_m, pose.y_m, pose.z_m, pose.heading_rad] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    // More layers, or a larger payload, than these fields hold is far past the limits; saturate
    // and let the receiver reject it.
    out.extend_from_slice(
        &u16::try_from(map.layers.len())
            .unwrap_or(u16::MAX)
            .to_le_bytes(),
    );
    out.extend_from_slice(&0u16.to_le_bytes());
    out.extend_from_slice(
        &u32::try_from(payload.len())
            .unwrap_or(u32::MAX)
            .to_le_bytes(),
    );
    debug_assert_eq!(out.len(), MAP_HEADER_LEN);

    let mut encoder = ZlibEncoder::new(out, Compression::new(ZLIB_LEVEL));
    // Writing into a Vec cannot fail.
    encoder.write_all(&payload).expect("zlib into a Vec");
    encoder.finish().expect("zlib into a Vec")
}

/// A cursor that checks every length before it reads.
struct Reader<'a> {
    bytes: &'a [u8],
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], MapFormatError> {
        if self.bytes.len() < n {
            return Err(MapFormatError::Truncated {
                what,
                need: n,
                have: self.bytes.len(),
            });
        }
        let (head, rest) = self.bytes.split_at(n);
        self.bytes = rest;
        Ok(head)
    }

    fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], MapFormatError> {
        let mut out = [0; N];
        out.copy_from_slice(self.take(N, what)?);
        Ok(out)
    }

    fn u8(&mut self, what: &'static str) -> Result<u8, MapFormatError> {
        Ok(self.array::<1>(what)?[0])
    }

    fn u16(&mut self, what: &'static str) -> Result<u16, MapFormatError> {
        Ok(u16::from_le_bytes(self.array(what)?))
    }

    fn u32(&mut self, what: &'static str) -> Result<u32, MapFormatError> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }

    fn u64(&mut self, what: &'static str) -> Result<u64, MapFormatError> {
        Ok(u64::from_le_bytes(self.array(what)?))
    }

    fn f32(&mut self, what: &'static str) -> Result<f32, MapFormatError> {
        Ok(f32::from_le_bytes(self.array(what)?))
    }

    fn f64(&mut self, what: &'static str) -> Result<f64, MapFormatError> {
        Ok(f64::from_le_bytes(self.array(what)?))
    }
}

/// Decodes a map from the binary format, checking every size before allocating. Does not run
/// [`Validate`]; use [`crate::codec::decode`], which does.
pub(crate) fn decode_map(bytes: &[u8]) -> Result<LocalMap, DecodeError> {
    let mut header = Reader { bytes };
    let magic = header.array::<4>("magic")?;
    if magic != MAP_MAGIC {
        return Err(MapFormatError::BadMagic { found: magic }.into());
    }
    let version = header.u16("version")?;
    if version != PROTOCOL_VERSION {
        return Err(DecodeError::Version {
            type_name: "local_map",
            found: u64::from(version),
        });
    }
    let flags = header.u16("flags")?;
    if flags & !FLAG_CAPTURE_POSE != 0 {
        return Err(MapFormatError::UnknownFlags { flags }.into());
    }
    let seq = header.u64("seq")?;
    let stamp_s = header.f64("stamp_s")?;
    let resolution_m = header.f64("resolution_m")?;
    let origin_x_m = header.f64("origin_x_m")?;
    let origin_y_m = header.f64("origin_y_m")?;
    let width = header.u32("width")?;
    let height = header.u32("height")?;
    let pose = CapturePose {
        x_m: header.f64("capture pose")?,
        y_m: header.f64("capture pose")?,
        z_m: header.f64("capture pose")?,
        heading_rad: header.f64("capture pose")?,
    };
    let layer_count = header.u16("layer_count")?;
    let reserved = header.u16("reserved")?;
    let payload_len = header.u32("payload_len")?;
    if reserved != 0 {
        return Err(MapFormatError::Reserved { found: reserved }.into());
    }

    // Bound everything that decides an allocation before inflating a single byte.
    if !(1..=MAX_MAP_SIDE).contains(&width) || !(1..=MAX_MAP_SIDE).contains(&height) {
        return Err(MapFormatError::Dimensions { width, height }.into());
    }
    if usize::from(layer_count) > MAX_LAYERS {
        return Err(MapFormatError::TooManyLayers { count: layer_count }.into());
    }
    let cells = u64::from(width) * u64::from(height);
    let values = cells * u64::from(layer_count);
    if values > MAX_MAP_VALUES {
        return Err(MapFormatError::TooManyValues { values }.into());
    }
    let layers = u64::from(layer_count);
    let fixed = (1 + LAYER_HEADER_LEN) as u64;
    let min = layers * (fixed + 1 + cells);
    let max = layers * (fixed + MAX_NAME_LEN as u64 + 4 * cells);
    let declared = u64::from(payload_len);
    if (layers > 0 && declared < min) || declared > max {
        return Err(MapFormatError::PayloadLength { declared, min, max }.into());
    }
    // Within `max`, which is at most about 2^28 bytes, so this fits `usize` on every target we
    // build for.
    let payload_len = payload_len as usize;

    let payload = inflate(header.bytes, payload_len)?;
    let cells = cells as usize;
    let mut reader = Reader { bytes: &payload };
    let mut decoded = Vec::with_capacity(usize::from(layer_count));
    for index in 0..usize::from(layer_count) {
        decoded.push(read_layer(&mut reader, index, cells)?);
    }
    if !reader.bytes.is_empty() {
        return Err(MapFormatError::TrailingPayload {
            count: reader.bytes.len(),
        }
        .into());
    }

    Ok(LocalMap {
        seq,
        stamp_s,
        capture_pose: (flags & FLAG_CAPTURE_POSE != 0).then_some(pose),
        resolution_m,
        origin_x_m,
        origin_y_m,
        width,
        height,
        layers: decoded,
    })
}

/// Inflates a zlib stream that must be exactly `expected` bytes long and fill `compressed` to
/// its end. Reads at most one byte past `expected`, so a zip bomb costs no more than an honest map.
fn inflate(compressed: &[u8], expected: usize) -> Result<Vec<u8>, MapFormatError> {
    let mut payload = Vec::with_capacity(expected);
    let mut limited = ZlibDecoder::new(compressed).take(expected as u64 + 1);
    limited
        .read_to_end(&mut payload)
        .map_err(MapFormatError::Zlib)?;
    if payload.len() > expected {
        return Err(MapFormatError::PayloadTooLong { declared: expected });
    }
    if payload.len() < expected {
        return Err(MapFormatError::PayloadTooShort {
            declared: expected,
            actual: payload.len(),
        });
    }
    let consumed = limited.into_inner().total_in();
    let trailing = compressed.len() as u64 - consumed;
    if trailing != 0 {
        return Err(MapFormatError::TrailingBytes {
            count: trailing as usize,
        });
    }
    Ok(payload)
}

fn read_layer(
    reader: &mut Reader<'_>,
    index: usize,
    cells: usize,
) -> Result<MapLayer, MapFormatError> {
    let name_len = usize::from(reader.u8("layer name length")?);
    let name = reader.take(name_len, "layer name")?;
    let name = std::str::from_utf8(name).map_err(|_| MapFormatError::LayerName {
        index,
        reason: "is not UTF-8",
    })?;
    check_layer_name(name).map_err(|reason| MapFormatError::LayerName { index, reason })?;
    let kind = reader.u8("quantisation kind")?;
    let storage_byte = reader.u8("storage")?;
    let parameter = reader.f32("quantisation parameter")?;
    let offset = reader.f64("offset")?;
    let scale = reader.f64("scale")?;
    let quantisation = match kind {
        0 => Quantisation::Raw,
        1 => Quantisation::Linear { step: parameter },
        2 => Quantisation::Log {
            rel_error: parameter,
        },
        kind => return Err(MapFormatError::UnknownQuantisation { index, kind }),
    };
    let storage = Storage::from_byte(storage_byte).ok_or(MapFormatError::UnknownStorage {
        index,
        storage: storage_byte,
    })?;
    if storage != Storage::F32 {
        if quantisation == Quantisation::Raw {
            return Err(MapFormatError::RawNotF32 { index });
        }
        if !(offset.is_finite() && scale.is_finite() && scale > 0.0) {
            return Err(MapFormatError::BadScale {
                index,
                offset,
                scale,
            });
        }
    }
    let data = reader.take(cells * storage.size(), "layer values")?;
    let log = matches!(quantisation, Quantisation::Log { .. });
    let dequantise = |q: u32| -> f32 {
        if q == storage.sentinel() {
            f32::NAN
        } else if log {
            if q == 0 {
                0.0
            } else {
                (offset + f64::from(q - 1) * scale).exp() as f32
            }
        } else {
            (offset + f64::from(q) * scale) as f32
        }
    };
    let values = match storage {
        Storage::F32 => data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        Storage::U8 => data.iter().map(|&b| dequantise(u32::from(b))).collect(),
        Storage::U16 => data
            .chunks_exact(2)
            .map(|c| dequantise(u32::from(u16::from_le_bytes([c[0], c[1]]))))
            .collect(),
        Storage::U32 => data
            .chunks_exact(4)
            .map(|c| dequantise(u32::from_le_bytes([c[0], c[1], c[2], c[3]])))
            .collect(),
    };
    Ok(MapLayer {
        name: name.to_owned(),
        quantisation,
        values,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layer(quantisation: Quantisation, values: Vec<f32>) -> MapLayer {
        MapLayer {
            name: "l".into(),
            quantisation,
            values,
        }
    }

    fn storage_of(quantisation: Quantisation, values: Vec<f32>) -> Storage {
        plan_layer(&layer(quantisation, values)).storage
    }

    #[test]
    fn storage_is_the_smallest_that_fits() {
        let mm = Quantisation::ELEVATION;
        assert_eq!(storage_of(mm, vec![0.0, 0.254]), Storage::U8);
        assert_eq!(storage_of(mm, vec![0.0, 0.255]), Storage::U16);
        assert_eq!(storage_of(mm, vec![-10.0, 10.0]), Storage::U16);
        assert_eq!(storage_of(mm, vec![0.0, 100.0]), Storage::U32);
        assert_eq!(storage_of(mm, vec![f32::NAN, f32::NAN]), Storage::U8);
        assert_eq!(
            storage_of(Quantisation::UNIT_INTERVAL, vec![0.0, 1.0]),
            Storage::U16
        );
        assert_eq!(
            storage_of(Quantisation::Linear { step: 1e-9 }, vec![0.0, 100.0]),
            Storage::F32
        );
        assert_eq!(storage_of(mm, vec![0.0, f32::INFINITY]), Storage::F32);
        assert_eq!(storage_of(Quantisation::Raw, vec![0.0]), Storage::F32);
        // 1 % over 1e-6..1e2 is about 925 codes.
        assert_eq!(
            storage_of(Quantisation::VARIANCE, vec![0.0, 1e-6, 1e2]),
            Storage::U16
        );
        assert_eq!(
            storage_of(Quantisation::VARIANCE, vec![0.0, 1e-3, 1e-2]),
            Storage::U8
        );
        assert_eq!(storage_of(Quantisation::VARIANCE, vec![-1.0]), Storage::F32);
    }
}
