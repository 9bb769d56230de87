//! Map files for other tools: a numpy `.npz` with every layer, and a ROS `map_server` map.
//!
//! # The `.npz`
//!
//! A zip archive (what `numpy.savez_compressed` writes) with one `.npy` array per layer plus a
//! JSON metadata entry:
//!
//! - `{layer}.npy`: `float32`, shape `(height, width)`, C order; `a[iy, ix]` is cell `(ix, iy)`,
//!   whose lower-left corner lies at `(origin_x_m + ix * resolution_m, origin_y_m + iy *
//!   resolution_m)` in the world frame. Row 0 is the **lowest** y (flip it, `a[::-1]`, to show it
//!   as an image with north up). NaN is unknown. A variance layer is named after its layer with
//!   `_variance` appended.
//! - `metadata.npy`: a 0-d unicode array holding one JSON object (`json.loads(str(z["metadata"]))`):
//!   `format` (`"terraprobe-map"`), `version` ([`MAPFILE_VERSION`]), `resolution_m`, `width`,
//!   `height`, `origin_x_m`, `origin_y_m`, `layers` (names, in archive order), `frame`
//!   (`"world"`), `row_order`, and whatever the writer adds (`extra`: the base station adds
//!   the map's `seq`, the time, its robots' poses, goals and paths, and the planner settings).
//!
//! ```python
//! import json, numpy as np
//! z = np.load("global_map.npz")
//! meta = json.loads(str(z["metadata"]))
//! planning = z["planning"]          # what the base station plans on
//! ```
//!
//! [`MapFile::from_npz`] reads what [`MapFile::to_npz`] writes, bit for bit, and also archives
//! written by numpy (`savez` or `savez_compressed`, little-endian `float32` or `float64` layers;
//! `float64` is rounded to `float32`).
//!
//! The zip archive is the `zip` crate's (deflate through `flate2`; zip64 where a member reaches
//! 4 GiB), the `.npy` arrays `npyz`'s. What this module adds is the layout above and the bounds
//! below, so that hostile bytes give an error, never a panic or an allocation out of proportion.
//!
//! # Sizes
//!
//! - At most [`MAX_SIDE`] cells a side and [`MAX_LAYER_BYTES`] (4 GiB) of layer values in all,
//!   at 4 bytes a cell per layer: one layer of `MAX_SIDE` x `MAX_SIDE` cells, or, say, 16 layers
//!   of 8192 x 8192. The writer and the reader both refuse more, from the dimensions and the
//!   number of layers, before they allocate anything. Reading needs the layers in memory, and
//!   the base station copies them into its own map, so a bound is needed. 4 GiB is four times
//!   the base station's largest map (16 layers of at most 16 million cells, its configuration's
//!   bound: 1 GiB), and leaves a reader on a 24 GiB machine room for its copies.
//! - A single layer of `MAX_SIDE` x `MAX_SIDE` cells is a member of 4 GiB and 128 bytes: such
//!   a member, and any member of more than 4 GiB less a margin, is written in zip64 (numpy
//!   reads it). Smaller ones stay plain zip, as before.
//! - The reader takes at most [`MAX_ENTRIES`] members, a metadata member of at most
//!   [`MAX_METADATA_BYTES`], a layer member of at most its shape's bytes (as `float64`) plus
//!   numpy's own header limit, and never reserves memory from a size that the archive states
//!   beyond what its compressed bytes could inflate to; it checks that the local headers agree
//!   with the central directory, that no two entries overlap, and every member's size and CRC.
//!
//! # The ROS map
//!
//! [`ros_map`] turns one layer of traversability scores `T` into a `map_server` pair: a binary
//! PGM (`P5`, 8-bit, first row north) and its YAML (`image`, `resolution`, `origin` of the
//! lower-left pixel, `negate: 0`, `occupied_thresh: 0.65`, `free_thresh: 0.196`, `mode:
//! trinary`). Pixels are three-valued, as `map_saver` writes them: `0` (occupied) where `T` is at
//! or below the planner's impassable threshold, `254` (free) where it is above, `205` (unknown)
//! where `T` is NaN.
//!
//! Invariant (like the rest of this crate): bytes in, bytes out; no file system access.

use std::io::{Cursor, Read, Write};

use npyz::WriterBuilder;
use serde_json::{Map, Value};
use zip::result::ZipError;
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, DateTime, ZipArchive, ZipWriter};

/// The `version` in the metadata; bumped when a reader of the old files could misread new ones.
pub const MAPFILE_VERSION: u32 = 1;
/// The `format` in the metadata.
pub const MAPFILE_FORMAT: &str = "terraprobe-map";
/// The metadata entry's name in the archive (without `.npy`).
pub const METADATA_ENTRY: &str = "metadata";
/// The most cells along either side that a file may declare (bounds what a reader allocates).
pub const MAX_SIDE: usize = 1 << 15;
/// The most entries an archive may have.
pub const MAX_ENTRIES: usize = 256;
/// The most bytes of layer values a map file may hold, 4 per cell per layer (`float32`): 4 GiB,
/// one layer of [`MAX_SIDE`] x [`MAX_SIDE`] cells. See the module's "Sizes" for why.
pub const MAX_LAYER_BYTES: u64 = 1 << 32;
/// The most bytes the metadata member may have uncompressed (4 per character): 64 MiB, a
/// thousand times what the base station writes with a few robots' paths.
pub const MAX_METADATA_BYTES: u64 = 64 << 20;

/// numpy's own bound on a `.npy` header's text (`np.load`'s `max_header_size`).
const MAX_NPY_HEADER: u64 = 10_000;
/// What comes before a `.npy` header's text: magic (6), version (2), length (2 or 4).
const NPY_PREAMBLE: u64 = 12;
/// The most that deflate inflates a byte to (a 258-byte match in a bit or two).
const DEFLATE_MAX_RATIO: u64 = 1032;
/// `numpy.savez_compressed` writes with zlib's default level; the fastest level compresses a
/// map (long runs of NaN) nearly as well, in a fraction of the time.
const DEFLATE_LEVEL: i64 = 1;
/// npyz writes and reads the headers (and the metadata's string); a layer's values, once npyz
/// has read that the header says `float32` or `float64`, little-endian, C order, of the shape
/// that the data holds exactly, are converted here a block at a time. npyz's writer takes them
/// one by one through `io::Write`: 10 s for a 4 GiB layer against 3.3 s in blocks (measured;
/// the base station saves its map every 10 s while it changes). Reading, the two measured alike
/// (the time goes to the memory), and blocks keep the two directions alike.
const VALUES_A_BLOCK: usize = 16 << 10;

/// What a `.npz` map file holds.
#[derive(Debug, Clone, PartialEq)]
pub struct MapFile {
    pub resolution_m: f64,
    pub width: usize,
    pub height: usize,
    /// The world position of the lower-left corner of cell `(0, 0)`.
    pub origin_x_m: f64,
    pub origin_y_m: f64,
    /// Named layers, each `width * height` values, row-major, row 0 at the lowest y.
    pub layers: Vec<(String, Vec<f32>)>,
    /// Writer-specific metadata, stored under `extra`.
    pub extra: Map<String, Value>,
}

/// Why a map file could not be read, or written.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MapFileError {
    #[error("not a zip archive (.npz): {0}")]
    Zip(String),
    #[error("entry {entry}: {reason}")]
    Npy { entry: String, reason: String },
    #[error("metadata: {0}")]
    Metadata(String),
    #[error("layer {0:?}: {1}")]
    Layer(String, String),
}

impl MapFile {
    /// The layer called `name`.
    pub fn layer(&self, name: &str) -> Option<&[f32]> {
        self.layers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_slice())
    }

    fn check(&self) -> Result<(), MapFileError> {
        if !(self.resolution_m.is_finite() && self.resolution_m > 0.0) {
            return Err(MapFileError::Metadata(format!(
                "resolution_m must be a positive number of metres, got {}",
                self.resolution_m
            )));
        }
        if self.width == 0 || self.height == 0 || self.width > MAX_SIDE || self.height > MAX_SIDE {
            return Err(MapFileError::Metadata(format!(
                "size must be 1 to {MAX_SIDE} cells a side, got {} x {}",
                self.width, self.height
            )));
        }
        if !(self.origin_x_m.is_finite() && self.origin_y_m.is_finite()) {
            return Err(MapFileError::Metadata("origin must be finite".to_owned()));
        }
        check_layer_bytes(self.width, self.height, self.layers.len())?;
        let mut seen = std::collections::HashSet::new();
        for (name, values) in &self.layers {
            if !valid_name(name) {
                return Err(MapFileError::Layer(
                    name.clone(),
                    "names are 1 to 64 characters of a-z A-Z 0-9 _ - . and not \"metadata\""
                        .to_owned(),
                ));
            }
            if !seen.insert(name.as_str()) {
                return Err(MapFileError::Layer(
                    name.clone(),
                    "appears twice".to_owned(),
                ));
            }
            if values.len() != self.width * self.height {
                return Err(MapFileError::Layer(
                    name.clone(),
                    format!(
                        "has {} values, the map {} x {} cells",
                        values.len(),
                        self.width,
                        self.height
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The metadata object, as stored.
    pub fn metadata(&self) -> Value {
        let mut m = Map::new();
        m.insert("format".into(), MAPFILE_FORMAT.into());
        m.insert("version".into(), MAPFILE_VERSION.into());
        m.insert("resolution_m".into(), self.resolution_m.into());
        m.insert("width".into(), self.width.into());
        m.insert("height".into(), self.height.into());
        m.insert("origin_x_m".into(), self.origin_x_m.into());
        m.insert("origin_y_m".into(), self.origin_y_m.into());
        m.insert("frame".into(), "world".into());
        m.insert(
            "row_order".into(),
            "a[iy, ix]; row 0 is the lowest y; cell (ix, iy) has its lower-left corner at \
             origin + (ix, iy) * resolution_m"
                .into(),
        );
        m.insert(
            "layers".into(),
            Value::Array(
                self.layers
                    .iter()
                    .map(|(n, _)| Value::from(n.as_str()))
                    .collect(),
            ),
        );
        m.insert("extra".into(), Value::Object(self.extra.clone()));
        Value::Object(m)
    }

    /// The `.npz` bytes (deflate-compressed entries, as `numpy.savez_compressed` writes).
    pub fn to_npz(&self) -> Result<Vec<u8>, MapFileError> {
        self.check()?;
        let mut zip = ZipWriter::new(Cursor::new(Vec::new()));
        let meta = self.metadata().to_string();
        let chars = meta.chars().count().max(1);
        start_member(&mut zip, METADATA_ENTRY, 4 * chars as u64)?;
        let descr = format!("<U{chars}");
        let mut npy = npyz::WriteOptions::<str>::new()
            .dtype(dtype(&descr)?)
            .shape(&[])
            .writer(&mut zip)
            .begin_nd()
            .map_err(|e| writing(METADATA_ENTRY, &e))?;
        npy.push(meta.as_str())
            .and_then(|()| npy.finish())
            .map_err(|e| writing(METADATA_ENTRY, &e))?;
        let shape = [self.height as u64, self.width as u64];
        let mut block = Vec::with_capacity(4 * VALUES_A_BLOCK);
        for (name, values) in &self.layers {
            start_member(&mut zip, name, 4 * values.len() as u64)?;
            npyz::WriteOptions::new_header_only()
                .dtype(dtype("<f4")?)
                .shape(&shape)
                .writer(&mut zip)
                .write_header_only()
                .map_err(|e| writing(name, &e))?;
            // The data: the values, little-endian, in blocks (see VALUES_A_BLOCK).
            for values in values.chunks(VALUES_A_BLOCK) {
                block.clear();
                block.extend(values.iter().flat_map(|v| v.to_le_bytes()));
                zip.write_all(&block).map_err(|e| writing(name, &e))?;
            }
        }
        let bytes = zip
            .finish()
            .map_err(|e| MapFileError::Zip(format!("writing the archive: {e}")))?;
        Ok(bytes.into_inner())
    }

    /// Reads a `.npz` map file. Every layer must have the metadata's shape.
    pub fn from_npz(bytes: &[u8]) -> Result<Self, MapFileError> {
        let mut archive = open_archive(bytes)?;
        let meta_entry = format!("{METADATA_ENTRY}.npy");
        let meta_bytes =
            read_member(&mut archive, &meta_entry, MAX_METADATA_BYTES)?.ok_or_else(|| {
                MapFileError::Metadata(
                    "no metadata.npy entry: not a terraprobe map file (np.savez it with \
                     metadata=json.dumps({...}))"
                        .to_owned(),
                )
            })?;
        let text = npy_read_text(&meta_bytes).map_err(|reason| MapFileError::Npy {
            entry: meta_entry,
            reason,
        })?;
        drop(meta_bytes);
        let meta: Value = serde_json::from_str(&text)
            .map_err(|e| MapFileError::Metadata(format!("not JSON: {e}")))?;
        let field = |name: &str| {
            meta.get(name)
                .ok_or_else(|| MapFileError::Metadata(format!("missing field {name:?}")))
        };
        let number = |name: &str| {
            field(name)?
                .as_f64()
                .ok_or_else(|| MapFileError::Metadata(format!("{name} must be a number")))
        };
        let count = |name: &str| {
            field(name)?
                .as_u64()
                .map(|v| v as usize)
                .ok_or_else(|| MapFileError::Metadata(format!("{name} must be a whole number")))
        };
        if let Some(format) = meta.get("format")
            && format != MAPFILE_FORMAT
        {
            return Err(MapFileError::Metadata(format!(
                "format is {format}, expected \"{MAPFILE_FORMAT}\""
            )));
        }
        if let Some(version) = meta.get("version").and_then(Value::as_u64)
            && version > u64::from(MAPFILE_VERSION)
        {
            return Err(MapFileError::Metadata(format!(
                "version {version} is newer than this reader's {MAPFILE_VERSION}"
            )));
        }
        let mut file = MapFile {
            resolution_m: number("resolution_m")?,
            width: count("width")?,
            height: count("height")?,
            origin_x_m: number("origin_x_m")?,
            origin_y_m: number("origin_y_m")?,
            layers: Vec::new(),
            extra: match meta.get("extra") {
                Some(Value::Object(m)) => m.clone(),
                _ => Map::new(),
            },
        };
        file.check()?;
        let names: Vec<String> = match meta.get("layers") {
            Some(Value::Array(list)) => list
                .iter()
                .map(|v| {
                    v.as_str().map(str::to_owned).ok_or_else(|| {
                        MapFileError::Metadata("layers must be a list of names".into())
                    })
                })
                .collect::<Result<_, _>>()?,
            // Written by hand with numpy: every other entry is a layer, in archive order.
            _ => archive
                .file_names()
                .filter_map(Result::ok)
                .filter_map(|n| n.strip_suffix(".npy").map(str::to_owned))
                .filter(|n| n != METADATA_ENTRY)
                .collect(),
        };
        // Before any layer is read: what they would take in memory.
        check_layer_bytes(file.width, file.height, names.len())?;
        let cells = file.width * file.height;
        // A layer member: numpy's largest header and the values as float64, at most.
        let max_member = NPY_PREAMBLE + MAX_NPY_HEADER + 8 * cells as u64;
        for name in names {
            let entry = format!("{name}.npy");
            let data = read_member(&mut archive, &entry, max_member)?.ok_or_else(|| {
                MapFileError::Layer(name.clone(), "listed but not in the archive".into())
            })?;
            let (shape, values) =
                npy_read_floats(&data).map_err(|reason| MapFileError::Npy { entry, reason })?;
            if shape != [file.height, file.width] {
                return Err(MapFileError::Layer(
                    name,
                    format!(
                        "shape {shape:?}, the metadata says ({}, {})",
                        file.height, file.width
                    ),
                ));
            }
            file.layers.push((name, values));
        }
        file.check()?;
        Ok(file)
    }
}

/// `layers` layers of `width` x `height` cells as `float32` bytes, if within [`MAX_LAYER_BYTES`].
fn check_layer_bytes(width: usize, height: usize, layers: usize) -> Result<u64, MapFileError> {
    let bytes = (width as u64)
        .checked_mul(height as u64)
        .and_then(|cells| cells.checked_mul(layers as u64))
        .and_then(|values| values.checked_mul(4))
        .filter(|&bytes| bytes <= MAX_LAYER_BYTES);
    bytes.ok_or_else(|| {
        MapFileError::Metadata(format!(
            "{layers} layers of {width} x {height} cells are more than the {MAX_LAYER_BYTES} \
             bytes (4 GiB) of float32 values that a map file may hold"
        ))
    })
}

fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name != METADATA_ENTRY
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
}

// ----- ROS map_server -----

/// A `map_server` map: the YAML text and the PGM image it names.
#[derive(Debug, Clone, PartialEq)]
pub struct RosMap {
    pub yaml: String,
    pub pgm: Vec<u8>,
}

/// The pixel of an occupied cell.
pub const ROS_OCCUPIED: u8 = 0;
/// The pixel of a free cell.
pub const ROS_FREE: u8 = 254;
/// The pixel of an unknown cell.
pub const ROS_UNKNOWN: u8 = 205;
/// `occupied_thresh` and `free_thresh`, `map_saver`'s.
pub const ROS_OCCUPIED_THRESH: f64 = 0.65;
pub const ROS_FREE_THRESH: f64 = 0.196;

/// Exports `layer` (traversability scores in `[0, 1]`) as a ROS map; `image_name` is the PGM's
/// file name as the YAML refers to it (beside the YAML). A cell is occupied when its score is
/// `<= impassable_threshold`.
pub fn ros_map(
    file: &MapFile,
    layer: &str,
    image_name: &str,
    impassable_threshold: f64,
) -> Result<RosMap, MapFileError> {
    file.check()?;
    let values = file
        .layer(layer)
        .ok_or_else(|| MapFileError::Layer(layer.to_owned(), "no such layer".to_owned()))?;
    let (w, h) = (file.width, file.height);
    let header = format!("P5\n# terraprobe {layer}\n{w} {h}\n255\n");
    let mut pgm = Vec::with_capacity(header.len() + w * h);
    pgm.extend_from_slice(header.as_bytes());
    // PGM rows run top-down (north first); map rows bottom-up.
    for y in (0..h).rev() {
        pgm.extend(values[y * w..(y + 1) * w].iter().map(|&t| {
            if t.is_nan() {
                ROS_UNKNOWN
            } else if f64::from(t) <= impassable_threshold {
                ROS_OCCUPIED
            } else {
                ROS_FREE
            }
        }));
    }
    let yaml = format!(
        "# terraprobe: the {layer} layer; occupied where T <= {impassable_threshold}, unknown \
         where nothing is known\nimage: {image_name}\nmode: trinary\nresolution: {}\norigin: \
         [{}, {}, 0.0]\nnegate: 0\noccupied_thresh: {ROS_OCCUPIED_THRESH}\nfree_thresh: \
         {ROS_FREE_THRESH}\n",
        file.resolution_m, file.origin_x_m, file.origin_y_m
    );
    Ok(RosMap { yaml, pgm })
}

// ----- .npy (npyz), inside the zip archive (zip) -----

/// A dtype from its numpy text (`"<f4"`).
fn dtype(descr: &str) -> Result<npyz::DType, MapFileError> {
    let ty: npyz::TypeStr = descr.parse().map_err(|e| MapFileError::Npy {
        entry: descr.to_owned(),
        reason: format!("{e}"),
    })?;
    Ok(npyz::DType::Plain(ty))
}

fn writing(name: &str, e: &dyn std::fmt::Display) -> MapFileError {
    MapFileError::Npy {
        entry: format!("{name}.npy"),
        reason: format!("writing: {e}"),
    }
}

/// Whether a member of about `data_bytes` bytes (its `.npy` header aside) needs zip64: 4 GiB
/// or more, uncompressed or compressed. Deflate can grow incompressible bytes a little (5 bytes
/// a 64 KiB block), so this keeps a margin of a thousandth.
fn needs_zip64(data_bytes: u64) -> bool {
    let npy = data_bytes.saturating_add(4096);
    npy.saturating_add(npy / 1000) >= zip::ZIP64_BYTES_THR
}

/// Starts the member `{name}.npy`: deflate, a fixed date (1980-01-01, so that the same map gives
/// the same bytes), zip64 if it needs it.
fn start_member(
    zip: &mut ZipWriter<Cursor<Vec<u8>>>,
    name: &str,
    data_bytes: u64,
) -> Result<(), MapFileError> {
    let options = SimpleFileOptions::default()
        .compression_method(CompressionMethod::Deflated)
        .compression_level(Some(DEFLATE_LEVEL))
        .last_modified_time(DateTime::default())
        .unix_permissions(0o644)
        .large_file(needs_zip64(data_bytes));
    zip.start_file(format!("{name}.npy"), options)
        .map_err(|e| writing(name, &e))
}

fn zip_error(e: ZipError) -> MapFileError {
    MapFileError::Zip(e.to_string())
}

/// The archive, if its directory holds together: at most [`MAX_ENTRIES`] entries, no two
/// with one name, every local header as the central directory describes it, no two entries
/// overlapping and none unlisted (the `zip` crate's checks).
fn open_archive(bytes: &[u8]) -> Result<ZipArchive<Cursor<&[u8]>>, MapFileError> {
    let mut archive = ZipArchive::new(Cursor::new(bytes)).map_err(zip_error)?;
    if archive.len() > MAX_ENTRIES {
        return Err(MapFileError::Zip(format!(
            "{} entries, at most {MAX_ENTRIES}",
            archive.len()
        )));
    }
    archive.validate_header_consistency().map_err(zip_error)?;
    Ok(archive)
}

/// The uncompressed bytes of the member `name`, or `None` if there is none. The size that the
/// archive states must be at most `max_len` and must be what the member holds (the CRC too);
/// no more memory is reserved up front than the member's compressed bytes can inflate to, so a
/// lying size costs nothing.
fn read_member(
    archive: &mut ZipArchive<Cursor<&[u8]>>,
    name: &str,
    max_len: u64,
) -> Result<Option<Vec<u8>>, MapFileError> {
    let reason = |reason: String| MapFileError::Zip(format!("{name}: {reason}"));
    let file = match archive.by_name(name) {
        Ok(file) => file,
        Err(ZipError::FileNotFound) => return Ok(None),
        Err(e) => return Err(reason(e.to_string())),
    };
    if file.encrypted() {
        return Err(reason("encrypted".into()));
    }
    let ratio = match file.compression() {
        CompressionMethod::Stored => 1,
        CompressionMethod::Deflated => DEFLATE_MAX_RATIO,
        m => {
            return Err(reason(format!(
                "compression method {m} (only stored and deflate)"
            )));
        }
    };
    let len = file.size();
    if len > max_len {
        return Err(reason(format!(
            "{len} bytes is too large (at most {max_len} here)"
        )));
    }
    let plausible = file
        .compressed_size()
        .saturating_mul(ratio)
        .saturating_add(64);
    let mut data = Vec::with_capacity(usize::try_from(len.min(plausible)).unwrap_or(0));
    file.take(len.saturating_add(1))
        .read_to_end(&mut data)
        .map_err(|e| reason(e.to_string()))?;
    if data.len() as u64 != len {
        return Err(reason(format!(
            "corrupt: {} bytes, the directory says {len}",
            data.len()
        )));
    }
    Ok(Some(data))
}

/// A `.npy` array's header and the bytes after it. npyz reads the header; two things are checked
/// before, since npyz trusts them: the header's length (npyz allocates what it says; numpy
/// refuses more than [`MAX_NPY_HEADER`] bytes, and so does this) and the shape, whose product
/// npyz takes unchecked (a panic in a debug build on `(2**32, 2**32)`). The data must then be
/// exactly the shape's bytes, so that nothing read from it allocates more than the member holds.
fn npy_parse(bytes: &[u8]) -> Result<(npyz::NpyHeader, &[u8]), String> {
    if !bytes.starts_with(b"\x93NUMPY") {
        return Err("not a .npy array (no \\x93NUMPY magic)".into());
    }
    let (start, len) = match (bytes.get(6), bytes.get(8..10), bytes.get(8..12)) {
        (Some(1), Some(&[a, b]), _) => (10, u64::from(u16::from_le_bytes([a, b]))),
        (Some(2 | 3), _, Some(&[a, b, c, d])) => (12, u64::from(u32::from_le_bytes([a, b, c, d]))),
        (Some(1..=3), ..) => return Err("truncated header".into()),
        (v, ..) => return Err(format!("unsupported .npy version {v:?}")),
    };
    if len > MAX_NPY_HEADER {
        return Err(format!(
            "a header of {len} bytes, more than numpy's {MAX_NPY_HEADER}"
        ));
    }
    let text = bytes
        .get(start..start + len as usize)
        .ok_or("header runs past the end")?;
    let text = std::str::from_utf8(text).map_err(|_| "header is not text")?;
    check_shape(text, bytes.len() as u64)?;
    let mut rest = bytes;
    let header = npyz::NpyHeader::from_reader(&mut rest).map_err(|e| format!("header: {e}"))?;
    if header.order() == npyz::Order::Fortran {
        return Err("Fortran-ordered arrays are not supported (np.ascontiguousarray it)".into());
    }
    let item = header
        .dtype()
        .num_bytes()
        .ok_or_else(|| format!("dtype {:?}: not of a fixed size", descr(&header)))?;
    let want = header.len().checked_mul(item as u64);
    if want != Some(rest.len() as u64) {
        return Err(format!(
            "{} data bytes for shape {:?} of {}",
            rest.len(),
            header.shape(),
            descr(&header)
        ));
    }
    Ok((header, rest))
}

/// The header's `shape`, parsed as numpy's Python literal: each dimension at least 1 (no array
/// of ours is empty) and their product at most `limit`, so that no product of them overflows.
fn check_shape(text: &str, limit: u64) -> Result<(), String> {
    use py_literal::Value as Py;
    let value: Py = text
        .trim_end()
        .parse()
        .map_err(|e: py_literal::ParseError| {
            // pest's message spans lines and quotes the text (up to 10 kB): the start will do.
            let e = e.to_string();
            let e: String = e.split_whitespace().collect::<Vec<_>>().join(" ");
            format!(
                "header is not a Python literal: {}",
                e.chars().take(120).collect::<String>()
            )
        })?;
    let shape = value
        .as_dict()
        .and_then(|items| {
            items
                .iter()
                .find(|(k, _)| k.as_string().is_some_and(|k| k == "shape"))
        })
        .and_then(|(_, v)| v.as_tuple().or_else(|| v.as_list()))
        .ok_or("header has no shape tuple")?;
    let mut product: u64 = 1;
    for dim in shape {
        let n = dim
            .as_integer()
            .and_then(|n| u64::try_from(n).ok())
            .filter(|&n| n >= 1)
            .ok_or_else(|| format!("bad shape {text:?}"))?;
        product = product
            .checked_mul(n)
            .filter(|&p| p <= limit)
            .ok_or("array too large")?;
    }
    Ok(())
}

/// The dtype as numpy writes it (`<f4`), or npyz's description of one that is not plain.
fn descr(header: &npyz::NpyHeader) -> String {
    match header.dtype() {
        npyz::DType::Plain(ty) => ty.to_string(),
        other => other.descr(),
    }
}

/// The shape and values of a 2-D `float32` or `float64` array.
fn npy_read_floats(bytes: &[u8]) -> Result<(Vec<usize>, Vec<f32>), String> {
    let (header, data) = npy_parse(bytes)?;
    let shape: Vec<usize> = header.shape().iter().map(|&n| n as usize).collect();
    if shape.len() != 2 {
        return Err(format!("expected a 2-D array, got shape {shape:?}"));
    }
    if shape[0] * shape[1] > MAX_SIDE * MAX_SIDE {
        return Err("array too large".into());
    }
    // npy_parse checked that the data holds exactly the shape's values.
    let values = match descr(&header).as_str() {
        "<f4" => data
            .as_chunks::<4>()
            .0
            .iter()
            .map(|&b| f32::from_le_bytes(b))
            .collect(),
        "<f8" => data
            .as_chunks::<8>()
            .0
            .iter()
            .map(|&b| f64::from_le_bytes(b) as f32)
            .collect(),
        other => {
            return Err(format!(
                "dtype {other:?}: layers must be little-endian float32 or float64"
            ));
        }
    };
    Ok((shape, values))
}

/// A string array's text: one string (`<U{n}` or `|S{n}`), or bytes (`|u1`, up to a NUL).
fn npy_read_text(bytes: &[u8]) -> Result<String, String> {
    let (header, data) = npy_parse(bytes)?;
    let descr = descr(&header);
    let file = npyz::NpyFile::with_header(header, data);
    if descr.starts_with("<U") || descr.starts_with("|S") {
        let mut strings = file.into_vec::<String>().map_err(|e| e.to_string())?;
        match strings.len() {
            1 => Ok(strings.swap_remove(0)),
            n => Err(format!("{n} strings, expected one")),
        }
    } else if descr == "|u1" {
        let mut bytes = file.into_vec::<u8>().map_err(|e| e.to_string())?;
        if let Some(end) = bytes.iter().position(|&b| b == 0) {
            bytes.truncate(end);
        }
        String::from_utf8(bytes).map_err(|_| "not UTF-8".to_owned())
    } else {
        Err(format!("dtype {descr:?}: expected a string"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> MapFile {
        let (w, h) = (7, 5);
        let t: Vec<f32> = (0..w * h)
            .map(|i| match i % 5 {
                0 => f32::NAN,
                1 => 0.0,
                2 => 0.04,
                3 => 0.5,
                _ => 1.0,
            })
            .collect();
        let e: Vec<f32> = (0..w * h).map(|i| i as f32 * 0.125 - 1.0).collect();
        let mut extra = Map::new();
        extra.insert("seq".into(), 42.into());
        extra.insert("note".into(), "h\u{e9}llo \u{1F916}".into());
        MapFile {
            resolution_m: 0.05,
            width: w,
            height: h,
            origin_x_m: -3.25,
            origin_y_m: 1.5,
            layers: vec![("traversability".into(), t), ("elevation".into(), e)],
            extra,
        }
    }

    fn bits(file: &MapFile) -> Vec<(String, Vec<u32>)> {
        file.layers
            .iter()
            .map(|(n, v)| (n.clone(), v.iter().map(|x| x.to_bits()).collect()))
            .collect()
    }

    #[test]
    fn npz_round_trip_is_exact() {
        let file = sample();
        let bytes = file.to_npz().unwrap();
        let back = MapFile::from_npz(&bytes).unwrap();
        assert_eq!(bits(&back), bits(&file));
        assert_eq!(back.extra, file.extra);
        assert_eq!(
            (back.width, back.height, back.resolution_m),
            (file.width, file.height, file.resolution_m)
        );
        assert_eq!(
            (back.origin_x_m, back.origin_y_m),
            (file.origin_x_m, file.origin_y_m)
        );
        // Reproducible bytes.
        assert_eq!(file.to_npz().unwrap(), bytes);
    }

    /// The bytes of one member of an archive.
    fn member(bytes: &[u8], name: &str) -> Vec<u8> {
        let mut archive = open_archive(bytes).unwrap();
        read_member(&mut archive, name, 1 << 20).unwrap().unwrap()
    }

    #[test]
    fn npy_header_is_aligned_and_numpy_shaped() {
        let npy = member(&sample().to_npz().unwrap(), "traversability.npy");
        assert!(npy.starts_with(b"\x93NUMPY\x01\x00"));
        let len = u16::from_le_bytes([npy[8], npy[9]]) as usize;
        assert_eq!((10 + len) % 64, 0);
        let header = std::str::from_utf8(&npy[10..10 + len]).unwrap();
        // npyz writes the shape with a trailing comma, which numpy reads as the same tuple.
        assert!(
            header.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (5, 7, ), }"),
            "{header}"
        );
        assert!(header.ends_with('\n'));
        assert_eq!(npy.len(), 10 + len + 35 * 4);

        let meta = member(&sample().to_npz().unwrap(), "metadata.npy");
        let len = u16::from_le_bytes([meta[8], meta[9]]) as usize;
        let header = std::str::from_utf8(&meta[10..10 + len]).unwrap();
        let chars = sample().metadata().to_string().chars().count();
        assert!(
            header.starts_with(&format!(
                "{{'descr': '<U{chars}', 'fortran_order': False, 'shape': (), }}"
            )),
            "{header}"
        );
        assert_eq!(meta.len(), 10 + len + 4 * chars);
    }

    /// An archive of `.npy` members, stored (as `np.savez` writes them) or deflated.
    fn archive(members: &[(&str, Vec<u8>)], method: CompressionMethod) -> Vec<u8> {
        let mut zip = ZipWriter::new(Cursor::new(Vec::new()));
        for (name, data) in members {
            let options = SimpleFileOptions::default().compression_method(method);
            zip.start_file(*name, options).unwrap();
            zip.write_all(data).unwrap();
        }
        zip.finish().unwrap().into_inner()
    }

    /// A `.npy` array of `descr` and `shape` with `data` after the header, as npyz writes it.
    fn npy(descr: &str, shape: &[u64], data: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        npyz::WriteOptions::new_header_only()
            .dtype(dtype(descr).unwrap())
            .shape(shape)
            .writer(&mut out)
            .write_header_only()
            .unwrap();
        out.extend_from_slice(data);
        out
    }

    #[test]
    fn reads_stored_float64_entries() {
        // What `np.savez` (uncompressed) of a float64 array gives: method 0, <f8.
        let meta = member(&sample().to_npz().unwrap(), "metadata.npy");
        let bytes = archive(&[("metadata.npy", meta.clone())], CompressionMethod::Stored);
        // No layers listed in the archive: refused, naming the layer.
        let err = MapFile::from_npz(&bytes).unwrap_err();
        assert!(err.to_string().contains("traversability"), "{err}");

        let values: Vec<u8> = (0..35)
            .flat_map(|i| (f64::from(i) * 0.5).to_le_bytes())
            .collect();
        let f8 = npy("<f8", &[5, 7], &values);
        let (shape, read) = npy_read_floats(&f8).unwrap();
        assert_eq!(shape, vec![5, 7]);
        assert_eq!(read[3], 1.5);

        let bytes = archive(
            &[
                ("metadata.npy", meta),
                ("traversability.npy", f8.clone()),
                ("elevation.npy", f8),
            ],
            CompressionMethod::Stored,
        );
        let file = MapFile::from_npz(&bytes).unwrap();
        assert_eq!(file.layer("elevation").unwrap()[34], 17.0);
    }

    /// A version 1.0 `.npy` array with the header text given (npyz's writer would take the
    /// shapes below apart itself).
    fn raw_npy(dict: &str, data: &[u8]) -> Vec<u8> {
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(dict.len() as u16 + 1).to_le_bytes());
        out.extend_from_slice(dict.as_bytes());
        out.push(b'\n');
        out.extend_from_slice(data);
        out
    }

    #[test]
    fn refuses_bad_npy_headers_with_reasons() {
        let shaped = |shape: &str| {
            raw_npy(
                &format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}"),
                &[],
            )
        };
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (b"\x93NUMPX\x01\x00".to_vec(), "magic"),
            (b"\x93NUMPY\x04\x00\x10\x00".to_vec(), "version"),
            // A header that claims 4 GiB: refused from its length, before npyz allocates it.
            (
                b"\x93NUMPY\x02\x00\xff\xff\xff\xff{".to_vec(),
                "numpy's 10000",
            ),
            (
                b"\x93NUMPY\x01\x00\x40\x00{'descr'".to_vec(),
                "past the end",
            ),
            // Shapes that overflow npyz's product (a panic in a debug build), or are empty.
            (shaped("(4294967296, 4294967296)"), "too large"),
            (shaped("(18446744073709551615, 2)"), "too large"),
            (shaped("(18446744073709551616, 1)"), "bad shape"),
            (shaped("(0, 1099511627776, 1099511627776)"), "bad shape"),
            (shaped("(-1, 1)"), "bad shape"),
            (shaped("(1.5, 1)"), "bad shape"),
            (shaped("'wide'"), "no shape"),
            (
                raw_npy(
                    "{'descr': '<f4', 'fortran_order': True, 'shape': (1, 1), }",
                    &[0; 4],
                ),
                "Fortran",
            ),
            (npy("<f4", &[3, 3], &[0; 35]), "35 data bytes"),
            (npy("<i4", &[1, 1], &[0; 4]), "little-endian float32"),
            (npy(">f4", &[1, 1], &[0; 4]), "little-endian float32"),
            (npy("<f4", &[4], &[0; 16]), "2-D"),
            (
                b"\x93NUMPY\x01\x00\x10\x00{'descr': '<f4', ".to_vec(),
                "Python literal",
            ),
        ];
        for (bytes, want) in cases {
            let err = npy_read_floats(&bytes).unwrap_err();
            assert!(err.contains(want), "{err:?} should say {want:?}");
        }
        // Deeply nested brackets: an error, not a stack overflow, within numpy's length.
        let mut text = "{'descr': '<f4', 'fortran_order': False, 'shape': ".to_owned();
        text.push_str(&"(".repeat(9000));
        let mut deep = b"\x93NUMPY\x01\x00".to_vec();
        deep.extend_from_slice(&(text.len() as u16).to_le_bytes());
        deep.extend_from_slice(text.as_bytes());
        assert!(npy_read_floats(&deep).is_err());
        // Text: one string, or bytes.
        assert_eq!(npy_read_text(&npy("|S5", &[], b"ab\0\0\0")).unwrap(), "ab");
        assert_eq!(npy_read_text(&npy("|u1", &[4], b"{}\0x")).unwrap(), "{}");
        let two = npy("<U1", &[2], &[b'a', 0, 0, 0, b'b', 0, 0, 0]);
        assert!(npy_read_text(&two).unwrap_err().contains("2 strings"));
        assert!(
            npy_read_text(&npy("<f4", &[], &[0; 4]))
                .unwrap_err()
                .contains("string")
        );
    }

    #[test]
    fn layer_bytes_are_bounded_before_anything_is_allocated() {
        // One layer of MAX_SIDE x MAX_SIDE is the most: 4 GiB.
        assert_eq!(check_layer_bytes(MAX_SIDE, MAX_SIDE, 1).unwrap(), 1 << 32);
        assert_eq!(check_layer_bytes(8192, 8192, 16).unwrap(), 1 << 32);
        let err = check_layer_bytes(MAX_SIDE, MAX_SIDE, 2).unwrap_err();
        assert!(
            err.to_string().contains("2 layers of 32768 x 32768 cells"),
            "{err}"
        );
        assert!(err.to_string().contains("4 GiB"), "{err}");
        assert!(check_layer_bytes(8192, 8193, 16).is_err());
        assert!(check_layer_bytes(usize::MAX, usize::MAX, usize::MAX).is_err());
        // Zip64 from 4 GiB less a margin; the 4 GiB layer (its header aside) is past it.
        assert!(!needs_zip64(4_000_000_000));
        assert!(needs_zip64(4_292_000_000));
        assert!(needs_zip64(1 << 32));
    }

    #[test]
    fn refuses_bad_archives_with_reasons() {
        assert!(matches!(
            MapFile::from_npz(b"not a zip"),
            Err(MapFileError::Zip(_))
        ));
        let mut bytes = sample().to_npz().unwrap();
        // Flip a byte inside the first entry's compressed data: CRC or inflate fails.
        bytes[60] ^= 0xFF;
        assert!(MapFile::from_npz(&bytes).is_err());
        let mut wrong = sample();
        wrong.layers[0].1.pop();
        assert!(matches!(wrong.to_npz(), Err(MapFileError::Layer(..))));
        let mut named = sample();
        named.layers[0].0 = "metadata".into();
        assert!(named.to_npz().is_err());
    }

    #[test]
    fn ros_map_classifies_every_cell() {
        let file = sample();
        let ros = ros_map(&file, "traversability", "m.pgm", 0.05).unwrap();
        let header = format!("P5\n# terraprobe traversability\n{} {}\n255\n", 7, 5);
        assert!(ros.pgm.starts_with(header.as_bytes()));
        let pixels = &ros.pgm[header.len()..];
        assert_eq!(pixels.len(), 35);
        let t = file.layer("traversability").unwrap();
        for y in 0..5 {
            for x in 0..7 {
                let p = pixels[(4 - y) * 7 + x];
                let v = t[y * 7 + x];
                let want = if v.is_nan() {
                    ROS_UNKNOWN
                } else if f64::from(v) <= 0.05 {
                    ROS_OCCUPIED
                } else {
                    ROS_FREE
                };
                assert_eq!(p, want, "cell ({x}, {y}) T = {v}");
                // map_server's reading of the pixel agrees.
                let occ = (255.0 - f64::from(p)) / 255.0;
                let class = if occ > ROS_OCCUPIED_THRESH {
                    "occupied"
                } else if occ < ROS_FREE_THRESH {
                    "free"
                } else {
                    "unknown"
                };
                let expected = if v.is_nan() {
                    "unknown"
                } else if f64::from(v) <= 0.05 {
                    "occupied"
                } else {
                    "free"
                };
                assert_eq!(class, expected);
            }
        }
        assert!(ros.yaml.contains("image: m.pgm\n"));
        assert!(ros.yaml.contains("resolution: 0.05\n"));
        assert!(ros.yaml.contains("origin: [-3.25, 1.5, 0.0]\n"));
        assert!(ros.yaml.contains("occupied_thresh: 0.65\n"));
        assert!(ros.yaml.contains("free_thresh: 0.196\n"));
        assert!(ros_map(&file, "nope", "m.pgm", 0.05).is_err());
    }
}
