//! Map files (`protocol::mapfile`) as other tools write and read them: files of the earlier
//! hand-written zip writer and of numpy still load, numpy reads what we write (a layer of 4 GiB,
//! in zip64, too), maps over the size limit are refused before anything is allocated, and
//! hostile archives give errors: no panic, and no allocation beyond what their bytes hold.
//!
//! The interpreter: `$TERRAPROBE_PYTHON` (scripts/test.sh sets it), else the one that
//! `scripts/python-env.sh` creates or finds (as `tests/tests/python.rs`).

// Tests may unwrap: a panic is the failure report.
#![allow(clippy::unwrap_used)]

use std::io::{Cursor, Write};
use std::path::{Path, PathBuf};
use std::process::Command;

use protocol::mapfile::{MAX_ENTRIES, MAX_SIDE, MapFile, MapFileError};
use serde_json::{Map, Value, json};
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, ZipWriter};

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("TERRAPROBE_PYTHON") {
        return PathBuf::from(p);
    }
    let out = Command::new(workspace().join("scripts/python-env.sh"))
        .output()
        .expect("running scripts/python-env.sh");
    assert!(
        out.status.success(),
        "scripts/python-env.sh failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
}

/// Runs `script` with `args`; its last line of output is JSON.
fn run_python(script: &str, args: &[&Path]) -> Value {
    let out = Command::new(python())
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "python failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.lines().last().unwrap_or_default())
        .unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

fn temp_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("mapfile-{}-{name}", std::process::id()))
}

/// The map of the fixtures in `tests/mapfiles/`: NaN, 0, 0.04, 0.5, 1 in turn, and a ramp.
fn sample() -> MapFile {
    let (w, h) = (7, 5);
    let t: Vec<f32> = (0..w * h)
        .map(|i| [f32::NAN, 0.0, 0.04, 0.5, 1.0][i % 5])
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

fn bits(values: &[f32]) -> Vec<u32> {
    values.iter().map(|v| v.to_bits()).collect()
}

fn assert_same_map(a: &MapFile, b: &MapFile) {
    assert_eq!(
        (
            a.width,
            a.height,
            a.resolution_m,
            a.origin_x_m,
            a.origin_y_m
        ),
        (
            b.width,
            b.height,
            b.resolution_m,
            b.origin_x_m,
            b.origin_y_m
        )
    );
    let names = |f: &MapFile| f.layers.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
    assert_eq!(names(a), names(b));
    for ((name, x), (_, y)) in a.layers.iter().zip(&b.layers) {
        assert_eq!(bits(x), bits(y), "layer {name}");
    }
    assert_eq!(a.extra, b.extra);
}

/// Maps saved before the zip and npyz crates (the hand-written writer of this module, at
/// commit 90a9f63), and by numpy 2.4 (`savez_compressed` of float32, `savez` of float64),
/// still load, value for value.
#[test]
fn files_of_earlier_writers_and_of_numpy_still_load() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/mapfiles");
    for name in [
        "hand-written-zip-v1.npz",
        "numpy-savez-compressed.npz",
        "numpy-savez-float64.npz",
    ] {
        let bytes = std::fs::read(dir.join(name)).unwrap();
        let file = MapFile::from_npz(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_same_map(&file, &sample());
    }
}

/// What numpy makes of a file: each layer's shape, dtype and float32 bits, and the metadata.
const NUMPY_READS: &str = r#"
import json, sys
import numpy as np
z = np.load(sys.argv[1])
meta = json.loads(str(z["metadata"]))
layers = {}
for name in meta["layers"]:
    a = z[name]
    layers[name] = {"shape": list(a.shape), "dtype": str(a.dtype),
                    "bits": a.astype(np.float32).view(np.uint32).ravel().tolist()}
print(json.dumps({"files": z.files, "meta": meta, "layers": layers}))
"#;

#[test]
fn numpy_reads_what_we_write_bit_for_bit() {
    let file = sample();
    let path = temp_path("ours.npz");
    std::fs::write(&path, file.to_npz().unwrap()).unwrap();
    let numpy = run_python(NUMPY_READS, &[&path]);
    std::fs::remove_file(&path).unwrap();
    assert_eq!(
        numpy["files"],
        json!(["metadata", "traversability", "elevation"])
    );
    assert_eq!(numpy["meta"], file.metadata());
    for (name, values) in &file.layers {
        let layer = &numpy["layers"][name];
        assert_eq!(layer["shape"], json!([file.height, file.width]), "{name}");
        assert_eq!(layer["dtype"], "float32", "{name}");
        assert_eq!(layer["bits"], json!(bits(values)), "{name}");
    }
}

#[test]
fn we_read_what_numpy_writes() {
    let script = r#"
import json, sys
import numpy as np
rng = np.random.default_rng(7)
h, w = 9, 13
t = rng.random((h, w), dtype=np.float32)
t[2, 3] = np.nan
e = rng.normal(size=(h, w))
meta = dict(resolution_m=0.1, width=w, height=h, origin_x_m=1.0, origin_y_m=-2.0,
            layers=["traversability", "elevation"], extra={"by": "numpy"})
np.savez_compressed(sys.argv[1], metadata=json.dumps(meta), traversability=t, elevation=e)
# No "layers": every other member is a layer, in archive order.
del meta["layers"]
np.savez(sys.argv[2], metadata=json.dumps(meta), traversability=t, elevation=e)
print(json.dumps({"traversability": t.view(np.uint32).ravel().tolist(),
                  "elevation": e.astype(np.float32).view(np.uint32).ravel().tolist()}))
"#;
    let (compressed, stored) = (temp_path("numpy-c.npz"), temp_path("numpy-s.npz"));
    let numpy = run_python(script, &[&compressed, &stored]);
    for path in [&compressed, &stored] {
        let file = MapFile::from_npz(&std::fs::read(path).unwrap())
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        std::fs::remove_file(path).unwrap();
        assert_eq!((file.width, file.height), (13, 9));
        assert_eq!(file.extra["by"], "numpy");
        let names: Vec<&str> = file.layers.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["traversability", "elevation"]);
        for (name, values) in &file.layers {
            assert_eq!(json!(bits(values)), numpy[name], "{name}");
        }
    }
}

/// A map of one layer of `MAX_SIDE` x `MAX_SIDE` cells, the most a file may hold: 4 GiB of
/// values, a `.npy` member of 4 GiB and 128 bytes, so past zip's 32-bit sizes. The layer is
/// zeros but for three cells, so that its memory is never touched (the allocator's zeroed pages)
/// and the test costs seconds, not gigabytes: deflating 4 GiB is 3 to 4 s here, numpy's reading
/// it 6 s. numpy reads the header with its own `np.lib.format` and the data through `zipfile`
/// (which checks the size and CRC from the zip64 fields), a block at a time; `np.load` of the
/// layer would want 4 GiB. Reading it back with `from_npz` wants 8 GiB: see the ignored test
/// below.
fn four_gib_map() -> MapFile {
    let mut values = vec![0.0_f32; MAX_SIDE * MAX_SIDE];
    let last = values.len() - 1;
    values[0] = 1.5;
    values[MAX_SIDE * 1000 + 7] = f32::NAN;
    values[last] = -2.0;
    MapFile {
        resolution_m: 0.05,
        width: MAX_SIDE,
        height: MAX_SIDE,
        origin_x_m: 0.0,
        origin_y_m: 0.0,
        layers: vec![("elevation".into(), values)],
        extra: Map::new(),
    }
}

#[test]
fn a_layer_of_4_gib_is_written_in_zip64_and_numpy_reads_it() {
    let bytes = four_gib_map().to_npz().unwrap();
    let path = temp_path("4gib.npz");
    std::fs::write(&path, &bytes).unwrap();
    drop(bytes);
    let script = r#"
import json, sys, zipfile
import numpy as np
with zipfile.ZipFile(sys.argv[1]) as z:
    info = z.getinfo("elevation.npy")
    with z.open(info) as f:
        version = np.lib.format.read_magic(f)
        read_header = {(1, 0): np.lib.format.read_array_header_1_0,
                       (2, 0): np.lib.format.read_array_header_2_0}[version]
        shape, fortran, dtype = read_header(f)
        count, special = 0, {}
        while True:
            block = f.read(1 << 26)
            if not block:
                break
            a = np.frombuffer(block, dtype)
            for i in np.flatnonzero(a != 0):
                special[int(count + i)] = repr(float(a[i]))
            count += a.size
meta = json.loads(str(np.load(sys.argv[1])["metadata"]))
print(json.dumps({"file_size": info.file_size, "shape": list(shape), "fortran": fortran,
                  "dtype": str(dtype), "count": count, "special": special,
                  "width": meta["width"], "layers": meta["layers"]}))
"#;
    let numpy = run_python(script, &[&path]);
    std::fs::remove_file(&path).unwrap();
    let side = MAX_SIDE as u64;
    assert!(numpy["file_size"].as_u64().unwrap() > u64::from(u32::MAX));
    assert_eq!(numpy["file_size"], side * side * 4 + 128);
    assert_eq!(numpy["shape"], json!([side, side]));
    assert_eq!(numpy["fortran"], false);
    assert_eq!(numpy["dtype"], "float32");
    assert_eq!(numpy["count"], side * side);
    let nan_at = (side * 1000 + 7).to_string();
    let last = (side * side - 1).to_string();
    assert_eq!(
        numpy["special"],
        json!({"0": "1.5", nan_at: "nan", last: "-2.0"})
    );
    assert_eq!(numpy["width"], side);
    assert_eq!(numpy["layers"], json!(["elevation"]));
}

/// `from_npz` of the 4 GiB layer, zip64 on the reading side: 8 GiB of memory (the member and
/// the values) and 20 s on this machine, so not in every run:
/// `cargo test -p protocol --test mapfile -- --ignored`.
#[test]
#[ignore = "needs 8 GiB of memory and 20 s"]
fn a_layer_of_4_gib_reads_back() {
    let file = four_gib_map();
    let bytes = file.to_npz().unwrap();
    let back = MapFile::from_npz(&bytes).unwrap();
    let (ours, theirs) = (&file.layers[0].1, &back.layers[0].1);
    assert_eq!(ours.len(), theirs.len());
    assert!(
        ours.iter()
            .zip(theirs)
            .all(|(a, b)| a.to_bits() == b.to_bits())
    );
}

/// More than 4 GiB of layers: refused from the dimensions, writing or reading, before a byte
/// of them is allocated or read (the two layers here are the allocator's zeroed pages, never
/// touched; the file's metadata claims what no layer member holds).
#[test]
fn more_than_4_gib_of_layers_is_refused_before_anything_is_allocated() {
    let mut file = four_gib_map();
    file.layers
        .push(("slope".into(), vec![0.0; MAX_SIDE * MAX_SIDE]));
    let err = file.to_npz().unwrap_err();
    let message = "2 layers of 32768 x 32768 cells are more than the 4294967296 bytes (4 GiB) \
                   of float32 values that a map file may hold";
    assert_eq!(err, MapFileError::Metadata(message.into()));
    drop(file);

    let meta = metadata_claiming(MAX_SIDE, MAX_SIDE, &["elevation", "slope"]);
    let bytes = archive(&[("metadata.npy", meta)], false);
    let err = MapFile::from_npz(&bytes).unwrap_err();
    assert_eq!(err.to_string(), format!("metadata: {message}"));
}

// ----- hostile archives -----

/// A 0-d `<U` array of `text`, as numpy writes a string (built by hand: the test's own).
fn npy_text(text: &str) -> Vec<u8> {
    let chars: Vec<char> = text.chars().collect();
    let dict = format!(
        "{{'descr': '<U{}', 'fortran_order': False, 'shape': (), }}",
        chars.len()
    );
    let mut header = dict.into_bytes();
    // Spaces and a newline, so that the data starts at a multiple of 64.
    header.resize((10 + header.len() + 1).next_multiple_of(64) - 11, b' ');
    header.push(b'\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(&header);
    for c in chars {
        out.extend_from_slice(&u32::from(c).to_le_bytes());
    }
    out
}

/// A metadata member that claims `layers` of `width` x `height`.
fn metadata_claiming(width: usize, height: usize, layers: &[&str]) -> Vec<u8> {
    let mut meta = MapFile {
        width: 1,
        height: 1,
        layers: Vec::new(),
        ..sample()
    }
    .metadata();
    meta["width"] = width.into();
    meta["height"] = height.into();
    meta["layers"] = json!(layers);
    npy_text(&meta.to_string())
}

/// An archive of `members`, deflated, in zip64 if `zip64`.
fn archive(members: &[(&str, Vec<u8>)], zip64: bool) -> Vec<u8> {
    let mut zip = ZipWriter::new(Cursor::new(Vec::new()));
    for (name, data) in members {
        let options = SimpleFileOptions::default()
            .compression_method(CompressionMethod::Deflated)
            .large_file(zip64);
        zip.start_file(*name, options).unwrap();
        zip.write_all(data).unwrap();
    }
    zip.finish().unwrap().into_inner()
}

/// Where a local header (`PK\x03\x04`) or central directory entry (`PK\x01\x02`) keeps the
/// name's length, the extra field's length, the uncompressed size, and the name.
struct Layout {
    signature: &'static [u8; 4],
    name_len_at: usize,
    extra_len_at: usize,
    size_at: usize,
    name_at: usize,
}

const LOCAL: Layout = Layout {
    signature: b"PK\x03\x04",
    name_len_at: 26,
    extra_len_at: 28,
    size_at: 22,
    name_at: 30,
};
const CENTRAL: Layout = Layout {
    signature: b"PK\x01\x02",
    name_len_at: 28,
    extra_len_at: 30,
    size_at: 24,
    name_at: 46,
};

fn u16_at(bytes: &[u8], at: usize) -> usize {
    usize::from(u16::from_le_bytes([bytes[at], bytes[at + 1]]))
}

/// The offset of `name`'s header of `layout`.
fn header(bytes: &[u8], layout: &Layout, name: &str) -> usize {
    let found: Vec<usize> = (0..bytes.len().saturating_sub(layout.name_at + name.len()))
        .filter(|&i| {
            bytes[i..].starts_with(layout.signature)
                && u16_at(bytes, i + layout.name_len_at) == name.len()
                && bytes[i + layout.name_at..].starts_with(name.as_bytes())
        })
        .collect();
    assert_eq!(found.len(), 1, "{name}");
    found[0]
}

/// Sets the uncompressed size of `name`, in both its headers: in the zip64 extra fields if it
/// has them, else in the 32-bit fields. So the archive stays consistent, and only lies.
fn claim_size(bytes: &mut [u8], name: &str, size: u64) {
    for layout in [&LOCAL, &CENTRAL] {
        let at = header(bytes, layout, name);
        let extra = at + layout.name_at + name.len();
        let zip64 = u16_at(bytes, at + layout.extra_len_at) >= 20 && u16_at(bytes, extra) == 1;
        if zip64 {
            // The zip64 field: its id, its length, then the uncompressed size.
            bytes[extra + 4..extra + 12].copy_from_slice(&size.to_le_bytes());
        } else {
            let size = u32::try_from(size).unwrap();
            let size_at = at + layout.size_at;
            bytes[size_at..size_at + 4].copy_from_slice(&size.to_le_bytes());
        }
    }
}

fn write_u32(bytes: &mut [u8], at: usize, value: u32) {
    bytes[at..at + 4].copy_from_slice(&value.to_le_bytes());
}

/// Archives whose directory lies, each with a reason that `from_npz` must give (as part of
/// its message).
fn hostile_archives() -> Vec<(&'static str, Vec<u8>, &'static str)> {
    let mut cases = Vec::new();
    let ours = sample().to_npz().unwrap();
    let layer = |values: &[u8]| {
        let mut npy = b"\x93NUMPY\x01\x00\x76\x00".to_vec();
        let dict = format!(
            "{{'descr': '<f4', 'fortran_order': False, 'shape': ({MAX_SIDE}, {MAX_SIDE}), }}"
        );
        npy.extend_from_slice(format!("{dict:<117}\n").as_bytes());
        npy.extend_from_slice(values);
        npy
    };
    // The map is 32768 x 32768, one layer, whose member claims 1 TiB in zip64.
    let big = || metadata_claiming(MAX_SIDE, MAX_SIDE, &["elevation"]);
    let mut bytes = archive(
        &[
            ("metadata.npy", big()),
            ("elevation.npy", layer(&[0; 4096])),
        ],
        true,
    );
    claim_size(&mut bytes, "elevation.npy", 1 << 40);
    cases.push(("zip64 size of 1 TiB", bytes, "too large"));
    // ... claims 6 GiB, which the map's shape allows, and holds 4 kB: nothing of 6 GiB is
    // reserved, and the read finds the lie.
    let mut bytes = archive(
        &[
            ("metadata.npy", big()),
            ("elevation.npy", layer(&[0; 4096])),
        ],
        true,
    );
    claim_size(&mut bytes, "elevation.npy", 6 << 30);
    cases.push(("zip64 size of 6 GiB", bytes, "elevation.npy: corrupt"));
    // ... says 4 GiB and 128 bytes, holds 64 MiB of zeros (64 kB compressed): refused once 64
    // MiB are in, not 4 GiB.
    let mut bytes = archive(
        &[
            ("metadata.npy", big()),
            ("elevation.npy", layer(&vec![0; 64 << 20])),
        ],
        true,
    );
    claim_size(&mut bytes, "elevation.npy", (4 << 30) + 128);
    cases.push(("a member shorter than stated", bytes, "corrupt"));
    // A deflate bomb: 64 MiB of zeros that state 1000 bytes; reading stops at 1001.
    let mut bytes = archive(
        &[
            ("metadata.npy", big()),
            ("elevation.npy", layer(&vec![0; 64 << 20])),
        ],
        false,
    );
    claim_size(&mut bytes, "elevation.npy", 1000);
    cases.push(("a deflate bomb", bytes, "elevation.npy"));
    // The central directory points a member's data elsewhere, past the end, or gives it a
    // compressed size that the local header does not.
    let central = header(&ours, &CENTRAL, "elevation.npy");
    let mut bytes = ours.clone();
    write_u32(&mut bytes, central + 42, 7);
    cases.push(("a wrong offset", bytes, "not a zip archive"));
    let mut bytes = ours.clone();
    write_u32(&mut bytes, central + 42, 1 << 31);
    cases.push(("an offset past the end", bytes, "not a zip archive"));
    let mut bytes = ours.clone();
    let compressed = u32::from_le_bytes(bytes[central + 20..central + 24].try_into().unwrap());
    write_u32(&mut bytes, central + 20, compressed + 3);
    cases.push(("a compressed size that lies", bytes, "not a zip archive"));
    // Two entries on one member's bytes.
    let mut zip = ZipWriter::new(Cursor::new(Vec::new()));
    zip.start_file("metadata.npy", SimpleFileOptions::default())
        .unwrap();
    zip.write_all(&npy_text(&sample().metadata().to_string()))
        .unwrap();
    zip.start_file("traversability.npy", SimpleFileOptions::default())
        .unwrap();
    zip.write_all(&layer(&[])).unwrap();
    zip.shallow_copy_file("traversability.npy", "elevation.npy")
        .unwrap();
    let bytes = zip.finish().unwrap().into_inner();
    cases.push(("overlapping entries", bytes, "not a zip archive"));
    // Too many entries.
    let names: Vec<String> = (0..=MAX_ENTRIES).map(|i| format!("{i}.npy")).collect();
    let members: Vec<(&str, Vec<u8>)> = names.iter().map(|n| (n.as_str(), Vec::new())).collect();
    cases.push(("too many entries", archive(&members, false), "at most 256"));
    cases
}

/// Every hostile archive gives its error, within an address space of 1 GiB: the test runs
/// itself again under `prlimit --as` (a reservation of gigabytes there aborts the process).
#[test]
fn hostile_archives_give_errors_without_large_allocations() {
    let limit = 1u64 << 30;
    let exe = std::env::current_exe().unwrap();
    let out = Command::new("prlimit")
        .arg(format!("--as={limit}"))
        .arg(&exe)
        .args(["--exact", "hostile_archives_under_a_memory_limit"])
        .args(["--include-ignored", "--nocapture", "--test-threads=1"])
        .env("TERRAPROBE_MAPFILE_LIMITED", "1")
        .output();
    match out {
        Ok(out) => {
            let stdout = String::from_utf8_lossy(&out.stdout);
            assert!(
                out.status.success() && stdout.contains("1 passed"),
                "under a {limit}-byte address space: {}\n{stdout}\n{}",
                out.status,
                String::from_utf8_lossy(&out.stderr)
            );
        }
        // No prlimit (util-linux): the errors at least, without the bound.
        Err(e) => {
            eprintln!("prlimit: {e}; checking without a memory limit");
            check_hostile_archives();
        }
    }
}

#[test]
#[ignore = "run by hostile_archives_give_errors_without_large_allocations"]
fn hostile_archives_under_a_memory_limit() {
    assert!(
        std::env::var_os("TERRAPROBE_MAPFILE_LIMITED").is_some(),
        "run under prlimit by hostile_archives_give_errors_without_large_allocations"
    );
    check_hostile_archives();
}

fn check_hostile_archives() {
    for (case, bytes, reason) in hostile_archives() {
        let err = MapFile::from_npz(&bytes).expect_err(case).to_string();
        assert!(
            err.contains(reason),
            "{case}: {err:?} should say {reason:?}"
        );
        eprintln!("{case}: {err}");
    }
}

/// The map, in an archive of stored (uncompressed) members as `np.savez` writes them, so that
/// changed bytes land in the `.npy` headers and values, not in deflate's stream (which
/// `tests/codec.rs` changes in our own, compressed, files).
fn stored_sample() -> Vec<u8> {
    let file = sample();
    let ours = file.to_npz().unwrap();
    let mut archive = zip::ZipArchive::new(Cursor::new(&ours[..])).unwrap();
    let mut zip = ZipWriter::new(Cursor::new(Vec::new()));
    for i in 0..archive.len() {
        let mut member = archive.by_index(i).unwrap();
        let name = member.name().unwrap().into_owned();
        let mut data = Vec::new();
        std::io::Read::read_to_end(&mut member, &mut data).unwrap();
        let stored = SimpleFileOptions::default().compression_method(CompressionMethod::Stored);
        zip.start_file(name, stored).unwrap();
        zip.write_all(&data).unwrap();
    }
    zip.finish().unwrap().into_inner()
}

#[test]
fn a_stored_archive_reads_like_ours() {
    let file = MapFile::from_npz(&stored_sample()).unwrap();
    assert_same_map(&file, &sample());
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig {
        cases: std::env::var("TERRAPROBE_FUZZ_CASES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(512),
        ..proptest::prelude::ProptestConfig::default()
    })]

    /// Changed bytes in the headers and values of a stored archive: an error or a map, never a
    /// panic (CRCs catch most changes, so the CRC of each member is set right again too).
    #[test]
    fn changed_stored_members_never_panic(
        edits in proptest::collection::vec(
            (proptest::prelude::any::<proptest::sample::Index>(), proptest::prelude::any::<u8>()),
            1..6,
        ),
        fix_crc in proptest::prelude::any::<bool>(),
    ) {
        let mut bytes = stored_sample();
        // The members' bytes: after each local header, before the central directory.
        let central = bytes.windows(4).position(|w| w == b"PK\x01\x02").unwrap();
        for (at, value) in edits {
            let i = at.index(central);
            bytes[i] = value;
        }
        if fix_crc {
            restore_crcs(&mut bytes);
        }
        let _ = MapFile::from_npz(&bytes);
    }
}

/// Sets every local header's and central entry's CRC to that of the member's bytes as they are
/// now (stored members only; a header that no longer parses is left as it is).
fn restore_crcs(bytes: &mut [u8]) {
    let central = bytes
        .windows(4)
        .rposition(|w| w == b"PK\x01\x02")
        .unwrap_or(0);
    let mut local_crcs = Vec::new();
    let mut at = 0;
    while at + 30 <= bytes.len() && bytes[at..].starts_with(b"PK\x03\x04") {
        let size = u32::from_le_bytes(bytes[at + 18..at + 22].try_into().unwrap()) as usize;
        let data = at + 30 + u16_at(bytes, at + 26) + u16_at(bytes, at + 28);
        let Some(member) = bytes.get(data..data + size) else {
            return;
        };
        let crc = crc32(member);
        bytes[at + 14..at + 18].copy_from_slice(&crc.to_le_bytes());
        local_crcs.push(crc);
        at = data + size;
    }
    let mut at = bytes
        .windows(4)
        .position(|w| w == b"PK\x01\x02")
        .unwrap_or(bytes.len());
    for crc in local_crcs {
        if at + 46 > bytes.len() || at > central || !bytes[at..].starts_with(b"PK\x01\x02") {
            return;
        }
        bytes[at + 16..at + 20].copy_from_slice(&crc.to_le_bytes());
        at += 46 + u16_at(bytes, at + 28) + u16_at(bytes, at + 30) + u16_at(bytes, at + 32);
    }
}

/// CRC-32 (zip's), bit by bit: the test's own, slow and short.
fn crc32(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = (crc >> 1) ^ (0xEDB8_8320 & (crc & 1).wrapping_neg());
        }
    }
    !crc
}
