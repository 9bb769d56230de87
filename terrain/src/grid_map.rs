//! `GridMap`: named `f32` layers on one rectangular, axis-aligned geometry.
//!
//! The vocabulary follows ANYbotics' grid_map: named layers, `at(layer, index)`,
//! `at_position(layer, position)`, `index_of(position) -> Option<Index>`, `is_inside`, and a
//! `move_to` for robot-centric maps. Two conventions hold everywhere:
//!
//! - **Unknown is NaN.** A cell that has never been observed holds `f32::NAN` in every layer.
//! - **Every map lies on the world lattice of its resolution.** Cell `(x, y)` of a map covers
//!   `[(origin_cell[0] + x) * r, (origin_cell[0] + x + 1) * r) x [...]` for resolution `r`, so
//!   two maps with the same resolution always share cell borders and registering one into the
//!   other needs no resampling (see [`crate::registration`]).
//!
//! Storage is a circular buffer in both axes: `move_to` shifts the window by whole cells, clears
//! only the cells that enter it, and copies nothing.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A cell index: `x` counts cells along the world x axis, `y` along the world y axis, both from
/// the map's lower-left cell `(0, 0)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Index {
    pub x: usize,
    pub y: usize,
}

impl Index {
    pub const fn new(x: usize, y: usize) -> Self {
        Self { x, y }
    }
}

/// A position in the world frame, in metres.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Position {
    pub x: f64,
    pub y: f64,
}

impl Position {
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }

    pub fn distance_to(self, other: Position) -> f64 {
        (self.x - other.x).hypot(self.y - other.y)
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum GridMapError {
    #[error("grid map has no layer named {0:?}")]
    UnknownLayer(String),
    #[error("grid map already has a layer named {0:?}")]
    DuplicateLayer(String),
    #[error("invalid grid geometry: {0}")]
    InvalidGeometry(String),
    #[error("layer {layer:?} has {got} values, the geometry needs {expected}")]
    WrongLength {
        layer: String,
        expected: usize,
        got: usize,
    },
}

/// Where a map lies: its resolution, its size in cells and the lattice coordinate of its
/// lower-left cell.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Geometry {
    pub resolution_m: f64,
    pub width: usize,
    pub height: usize,
    /// World lattice coordinate of cell `(0, 0)`: its lower-left corner is at
    /// `origin_cell * resolution_m` metres.
    pub origin_cell: [i64; 2],
}

impl Geometry {
    /// A geometry whose lower-left corner is the lattice point nearest to `origin`.
    pub fn new(
        resolution_m: f64,
        width: usize,
        height: usize,
        origin: Position,
    ) -> Result<Self, GridMapError> {
        if !(resolution_m.is_finite() && resolution_m > 0.0) {
            return Err(GridMapError::InvalidGeometry(format!(
                "resolution must be a positive number of metres, got {resolution_m}"
            )));
        }
        if width == 0 || height == 0 {
            return Err(GridMapError::InvalidGeometry(format!(
                "size must be at least 1 x 1 cells, got {width} x {height}"
            )));
        }
        if !(origin.x.is_finite() && origin.y.is_finite()) {
            return Err(GridMapError::InvalidGeometry(format!(
                "origin must be finite, got ({}, {})",
                origin.x, origin.y
            )));
        }
        Ok(Self {
            resolution_m,
            width,
            height,
            origin_cell: [
                (origin.x / resolution_m).round() as i64,
                (origin.y / resolution_m).round() as i64,
            ],
        })
    }

    /// A geometry of `width_m x height_m` (rounded up to whole cells) whose centre is as near to
    /// `center` as the lattice allows.
    pub fn centered(
        resolution_m: f64,
        width_m: f64,
        height_m: f64,
        center: Position,
    ) -> Result<Self, GridMapError> {
        if !(width_m.is_finite() && height_m.is_finite() && width_m > 0.0 && height_m > 0.0) {
            return Err(GridMapError::InvalidGeometry(format!(
                "extent must be positive, got {width_m} x {height_m} m"
            )));
        }
        let width = (width_m / resolution_m).round().max(1.0) as usize;
        let height = (height_m / resolution_m).round().max(1.0) as usize;
        let mut geometry = Self::new(resolution_m, width, height, Position::default())?;
        geometry.origin_cell = geometry.origin_cell_for_center(center);
        Ok(geometry)
    }

    pub fn len(&self) -> usize {
        self.width * self.height
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Lower-left corner of cell `(0, 0)`, in metres.
    pub fn origin(&self) -> Position {
        Position::new(
            self.origin_cell[0] as f64 * self.resolution_m,
            self.origin_cell[1] as f64 * self.resolution_m,
        )
    }

    /// Width and height in metres.
    pub fn extent_m(&self) -> (f64, f64) {
        (
            self.width as f64 * self.resolution_m,
            self.height as f64 * self.resolution_m,
        )
    }

    /// Centre of the map in metres.
    pub fn center(&self) -> Position {
        let origin = self.origin();
        let (w, h) = self.extent_m();
        Position::new(origin.x + w / 2.0, origin.y + h / 2.0)
    }

    /// The world lattice cell that contains `position` (no bounds check).
    pub fn lattice_cell(&self, position: Position) -> [i64; 2] {
        [
            (position.x / self.resolution_m).floor() as i64,
            (position.y / self.resolution_m).floor() as i64,
        ]
    }

    /// The centre of world lattice cell `cell`, in metres (`[x, y]`).
    pub fn lattice_centre(&self, cell: [i64; 2]) -> [f64; 2] {
        [
            (cell[0] as f64 + 0.5) * self.resolution_m,
            (cell[1] as f64 + 0.5) * self.resolution_m,
        ]
    }

    fn origin_cell_for_center(&self, center: Position) -> [i64; 2] {
        let c = self.lattice_cell(center);
        [
            c[0] - (self.width / 2) as i64,
            c[1] - (self.height / 2) as i64,
        ]
    }

    pub fn index_of(&self, position: Position) -> Option<Index> {
        if !(position.x.is_finite() && position.y.is_finite()) {
            return None;
        }
        let c = self.lattice_cell(position);
        self.index_of_lattice(c)
    }

    /// The index of world lattice cell `cell`, if it lies in the map.
    pub fn index_of_lattice(&self, cell: [i64; 2]) -> Option<Index> {
        let x = cell[0] - self.origin_cell[0];
        let y = cell[1] - self.origin_cell[1];
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            Some(Index::new(x as usize, y as usize))
        } else {
            None
        }
    }

    /// Centre of cell `index`, in metres.
    pub fn position_of(&self, index: Index) -> Position {
        Position::new(
            (self.origin_cell[0] as f64 + index.x as f64 + 0.5) * self.resolution_m,
            (self.origin_cell[1] as f64 + index.y as f64 + 0.5) * self.resolution_m,
        )
    }

    pub fn is_inside(&self, position: Position) -> bool {
        self.index_of(position).is_some()
    }

    pub fn contains_index(&self, index: Index) -> bool {
        index.x < self.width && index.y < self.height
    }

    /// Row-major offset (`y * width + x`) of `index` in the logical order.
    pub fn linear(&self, index: Index) -> usize {
        index.y * self.width + index.x
    }

    /// Indices of the cells whose centres lie in the axis-aligned rectangle spanned by `a` and
    /// `b`, clipped to the map, row by row.
    pub fn rect_indices(&self, a: Position, b: Position) -> RectIter {
        let min = Position::new(a.x.min(b.x), a.y.min(b.y));
        let max = Position::new(a.x.max(b.x), a.y.max(b.y));
        let r = self.resolution_m;
        // The first cell whose centre is >= min, and the last whose centre is <= max.
        let lo = |v: f64, o: i64| ((v / r - 0.5).ceil() as i64 - o).max(0);
        let hi = |v: f64, o: i64, n: usize| ((v / r - 0.5).floor() as i64 - o).min(n as i64 - 1);
        let x0 = lo(min.x, self.origin_cell[0]);
        let y0 = lo(min.y, self.origin_cell[1]);
        let x1 = hi(max.x, self.origin_cell[0], self.width);
        let y1 = hi(max.y, self.origin_cell[1], self.height);
        RectIter::new(x0, y0, x1, y1)
    }

    /// Indices of the cells whose centres lie within `radius_m` of `center`, row by row.
    pub fn circle_indices(&self, center: Position, radius_m: f64) -> impl Iterator<Item = Index> {
        let radius_m = if radius_m.is_finite() {
            radius_m.max(0.0)
        } else {
            0.0
        };
        let r2 = radius_m * radius_m;
        let geometry = *self;
        self.rect_indices(
            Position::new(center.x - radius_m, center.y - radius_m),
            Position::new(center.x + radius_m, center.y + radius_m),
        )
        .filter(move |&i| {
            let p = geometry.position_of(i);
            let (dx, dy) = (p.x - center.x, p.y - center.y);
            dx * dx + dy * dy <= r2
        })
    }

    /// The cells a straight segment from `a` to `b` passes through, in order from `a`, clipped
    /// to the map (a supercover walk: every cell the segment touches, so that no obstacle cell
    /// can slip between two steps).
    pub fn line_indices(&self, a: Position, b: Position) -> Vec<Index> {
        let mut out = Vec::new();
        if !(a.x.is_finite() && a.y.is_finite() && b.x.is_finite() && b.y.is_finite()) {
            return out;
        }
        let r = self.resolution_m;
        let (ax, ay) = (a.x / r, a.y / r);
        let (bx, by) = (b.x / r, b.y / r);
        let mut cell = [ax.floor() as i64, ay.floor() as i64];
        let end = [bx.floor() as i64, by.floor() as i64];
        let (dx, dy) = (bx - ax, by - ay);
        let step = [dx.signum() as i64, dy.signum() as i64];
        // Parametric distance along the segment to the next vertical / horizontal cell border.
        let t_delta = [
            if dx != 0.0 {
                1.0 / dx.abs()
            } else {
                f64::INFINITY
            },
            if dy != 0.0 {
                1.0 / dy.abs()
            } else {
                f64::INFINITY
            },
        ];
        let first = |p: f64, c: i64, d: f64| {
            if d > 0.0 {
                (c as f64 + 1.0 - p) / d
            } else if d < 0.0 {
                (p - c as f64) / -d
            } else {
                f64::INFINITY
            }
        };
        let mut t_max = [first(ax, cell[0], dx), first(ay, cell[1], dy)];
        let steps = (end[0] - cell[0]).unsigned_abs() + (end[1] - cell[1]).unsigned_abs();
        for _ in 0..=steps {
            if let Some(index) = self.index_of_lattice(cell) {
                out.push(index);
            }
            if cell == end {
                break;
            }
            if t_max[0] < t_max[1] {
                cell[0] += step[0];
                t_max[0] += t_delta[0];
            } else {
                cell[1] += step[1];
                t_max[1] += t_delta[1];
            }
        }
        out
    }
}

/// A rectangle of cells, `x0..x0 + width` by `y0..y0 + height` (empty if either side is 0).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct CellRect {
    pub x0: usize,
    pub y0: usize,
    pub width: usize,
    pub height: usize,
}

impl CellRect {
    pub fn new(x0: usize, y0: usize, width: usize, height: usize) -> Self {
        Self {
            x0,
            y0,
            width,
            height,
        }
    }

    /// The rectangle of one cell.
    pub fn cell(index: Index) -> Self {
        Self::new(index.x, index.y, 1, 1)
    }

    pub fn is_empty(&self) -> bool {
        self.width == 0 || self.height == 0
    }

    /// One past the last column.
    pub fn x1(&self) -> usize {
        self.x0 + self.width
    }

    /// One past the last row.
    pub fn y1(&self) -> usize {
        self.y0 + self.height
    }

    /// The smallest rectangle holding both (an empty one adds nothing).
    pub fn union(self, other: CellRect) -> CellRect {
        if self.is_empty() {
            return other;
        }
        if other.is_empty() {
            return self;
        }
        let (x0, y0) = (self.x0.min(other.x0), self.y0.min(other.y0));
        let (x1, y1) = (self.x1().max(other.x1()), self.y1().max(other.y1()));
        CellRect::new(x0, y0, x1 - x0, y1 - y0)
    }

    /// The cells of both (empty if they do not overlap).
    pub fn intersection(self, other: CellRect) -> CellRect {
        let (x0, y0) = (self.x0.max(other.x0), self.y0.max(other.y0));
        let (x1, y1) = (self.x1().min(other.x1()), self.y1().min(other.y1()));
        if x1 <= x0 || y1 <= y0 {
            return CellRect::default();
        }
        CellRect::new(x0, y0, x1 - x0, y1 - y0)
    }

    /// Grown by `cells` on every side, then cut to a `width` x `height` grid.
    pub fn grown(self, cells: usize, width: usize, height: usize) -> CellRect {
        if self.is_empty() {
            return self;
        }
        let (x0, y0) = (self.x0.saturating_sub(cells), self.y0.saturating_sub(cells));
        let x1 = self.x1().saturating_add(cells).min(width);
        let y1 = self.y1().saturating_add(cells).min(height);
        CellRect::new(x0, y0, x1.saturating_sub(x0), y1.saturating_sub(y0))
    }

    pub fn contains(&self, x: usize, y: usize) -> bool {
        x >= self.x0 && x < self.x1() && y >= self.y0 && y < self.y1()
    }
}

/// Iterates over a rectangle of indices, row by row (x fastest).
#[derive(Clone, Debug)]
pub struct RectIter {
    x0: usize,
    x1: usize,
    y1: usize,
    next: Option<Index>,
}

impl RectIter {
    fn new(x0: i64, y0: i64, x1: i64, y1: i64) -> Self {
        let empty = x1 < x0 || y1 < y0 || x1 < 0 || y1 < 0;
        Self {
            x0: x0.max(0) as usize,
            x1: x1.max(0) as usize,
            y1: y1.max(0) as usize,
            next: (!empty).then(|| Index::new(x0.max(0) as usize, y0.max(0) as usize)),
        }
    }
}

impl Iterator for RectIter {
    type Item = Index;

    fn next(&mut self) -> Option<Index> {
        let current = self.next?;
        self.next = if current.x < self.x1 {
            Some(Index::new(current.x + 1, current.y))
        } else if current.y < self.y1 {
            Some(Index::new(self.x0, current.y + 1))
        } else {
            None
        };
        Some(current)
    }
}

/// A handle to a layer, for hot loops that should not look the name up per cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LayerId(usize);

#[derive(Clone, Debug, PartialEq)]
struct Layer {
    name: String,
    /// Values in storage order (see `GridMap::storage_offset`).
    data: Vec<f32>,
}

/// How far a `move_to` shifted the map, in cells.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shift {
    pub x: i64,
    pub y: i64,
}

/// Named `f32` layers over one [`Geometry`]. Unknown cells are NaN.
#[derive(Clone, Debug, PartialEq)]
pub struct GridMap {
    geometry: Geometry,
    /// Storage coordinate of logical cell `(0, 0)`; the buffer wraps around in both axes.
    start: [usize; 2],
    layers: Vec<Layer>,
}

impl GridMap {
    /// A map with the given layers, every cell unknown.
    pub fn new(geometry: Geometry, layer_names: &[&str]) -> Result<Self, GridMapError> {
        let mut map = Self {
            geometry,
            start: [0, 0],
            layers: Vec::new(),
        };
        for name in layer_names {
            map.add_layer(name, f32::NAN)?;
        }
        Ok(map)
    }

    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    pub fn resolution_m(&self) -> f64 {
        self.geometry.resolution_m
    }

    pub fn width(&self) -> usize {
        self.geometry.width
    }

    pub fn height(&self) -> usize {
        self.geometry.height
    }

    pub fn add_layer(&mut self, name: &str, fill: f32) -> Result<LayerId, GridMapError> {
        if self.has_layer(name) {
            return Err(GridMapError::DuplicateLayer(name.to_owned()));
        }
        self.layers.push(Layer {
            name: name.to_owned(),
            data: vec![fill; self.geometry.len()],
        });
        Ok(LayerId(self.layers.len() - 1))
    }

    /// Adds the layer if it is missing; returns its id either way.
    pub fn ensure_layer(&mut self, name: &str) -> LayerId {
        match self.layer_id(name) {
            Some(id) => id,
            None => {
                self.layers.push(Layer {
                    name: name.to_owned(),
                    data: vec![f32::NAN; self.geometry.len()],
                });
                LayerId(self.layers.len() - 1)
            }
        }
    }

    pub fn has_layer(&self, name: &str) -> bool {
        self.layer_id(name).is_some()
    }

    pub fn layer_id(&self, name: &str) -> Option<LayerId> {
        self.layers.iter().position(|l| l.name == name).map(LayerId)
    }

    /// The id of `name`, or an error that names the missing layer.
    pub fn require_layer(&self, name: &str) -> Result<LayerId, GridMapError> {
        self.layer_id(name)
            .ok_or_else(|| GridMapError::UnknownLayer(name.to_owned()))
    }

    pub fn layer_names(&self) -> impl Iterator<Item = &str> {
        self.layers.iter().map(|l| l.name.as_str())
    }

    /// Storage offset of a logical index (the buffer is circular after `move_to`).
    #[inline]
    pub fn storage_offset(&self, index: Index) -> usize {
        let w = self.geometry.width;
        let h = self.geometry.height;
        let mut sx = index.x + self.start[0];
        if sx >= w {
            sx -= w;
        }
        let mut sy = index.y + self.start[1];
        if sy >= h {
            sy -= h;
        }
        sy * w + sx
    }

    /// The value of `layer` at `index`; `None` for an unknown layer or an index outside the map
    /// (an unknown cell is `Some(NaN)`).
    pub fn at(&self, layer: &str, index: Index) -> Option<f32> {
        let id = self.layer_id(layer)?;
        self.get(id, index)
    }

    pub fn at_position(&self, layer: &str, position: Position) -> Option<f32> {
        let index = self.geometry.index_of(position)?;
        self.at(layer, index)
    }

    pub fn get(&self, layer: LayerId, index: Index) -> Option<f32> {
        if !self.geometry.contains_index(index) {
            return None;
        }
        Some(self.layers[layer.0].data[self.storage_offset(index)])
    }

    /// Sets one cell; indices outside the map are ignored and reported as `false`.
    pub fn set(&mut self, layer: LayerId, index: Index, value: f32) -> bool {
        if !self.geometry.contains_index(index) {
            return false;
        }
        let offset = self.storage_offset(index);
        self.layers[layer.0].data[offset] = value;
        true
    }

    pub fn set_by_name(
        &mut self,
        layer: &str,
        index: Index,
        value: f32,
    ) -> Result<bool, GridMapError> {
        let id = self.require_layer(layer)?;
        Ok(self.set(id, index, value))
    }

    /// The raw storage of a layer, in storage order. Use `storage_offset` to address it.
    pub fn storage(&self, layer: LayerId) -> &[f32] {
        &self.layers[layer.0].data
    }

    pub fn storage_mut(&mut self, layer: LayerId) -> &mut [f32] {
        &mut self.layers[layer.0].data
    }

    /// Two layers at once, one mutable, for loops that read one layer and write another.
    pub fn storage_pair_mut(&mut self, read: LayerId, write: LayerId) -> (&[f32], &mut [f32]) {
        assert_ne!(
            read.0, write.0,
            "storage_pair_mut needs two distinct layers"
        );
        if read.0 < write.0 {
            let (a, b) = self.layers.split_at_mut(write.0);
            (&a[read.0].data, &mut b[0].data)
        } else {
            let (a, b) = self.layers.split_at_mut(read.0);
            (&b[0].data, &mut a[write.0].data)
        }
    }

    /// Two layers at once, both mutable (for filters that keep a value and its variance).
    pub fn storage_two_mut(&mut self, a: LayerId, b: LayerId) -> (&mut [f32], &mut [f32]) {
        assert_ne!(a.0, b.0, "storage_two_mut needs two distinct layers");
        if a.0 < b.0 {
            let (lo, hi) = self.layers.split_at_mut(b.0);
            (&mut lo[a.0].data, &mut hi[0].data)
        } else {
            let (lo, hi) = self.layers.split_at_mut(a.0);
            (&mut hi[0].data, &mut lo[b.0].data)
        }
    }

    /// Storage row base (`storage_y * width`) of each logical row and storage column of each
    /// logical column: with these two tables a hot loop addresses the circular buffer with two
    /// look-ups and no modulo.
    pub fn storage_tables(&self) -> (Vec<usize>, Vec<usize>) {
        let (w, h) = (self.geometry.width, self.geometry.height);
        let rows = (0..h).map(|y| ((y + self.start[1]) % h) * w).collect();
        let cols = (0..w).map(|x| (x + self.start[0]) % w).collect();
        (rows, cols)
    }

    /// Is the storage in logical order (no wrap-around since creation or the last `reset`)?
    pub fn is_contiguous(&self) -> bool {
        self.start == [0, 0]
    }

    /// The storage range holding logical row `y` as at most two runs `(offset, logical_x, len)`.
    pub fn row_runs(&self, y: usize) -> [(usize, usize, usize); 2] {
        let w = self.geometry.width;
        let mut sy = y + self.start[1];
        if sy >= self.geometry.height {
            sy -= self.geometry.height;
        }
        let base = sy * w;
        let first_len = w - self.start[0];
        [
            (base + self.start[0], 0, first_len),
            (base, first_len, w - first_len),
        ]
    }

    /// A copy of `layer` in logical row-major order (`values[y * width + x]`).
    pub fn to_row_major(&self, layer: LayerId) -> Vec<f32> {
        let mut out = vec![0.0; self.geometry.len()];
        self.copy_row_major(layer, &mut out);
        out
    }

    /// Copies `layer` into `out` in logical row-major order; `out.len()` must be `width*height`.
    pub fn copy_row_major(&self, layer: LayerId, out: &mut [f32]) {
        let w = self.geometry.width;
        let data = &self.layers[layer.0].data;
        for y in 0..self.geometry.height {
            for (offset, x, len) in self.row_runs(y) {
                let dst = y * w + x;
                out[dst..dst + len].copy_from_slice(&data[offset..offset + len]);
            }
        }
    }

    /// Overwrites `layer` from `values` in logical row-major order.
    pub fn write_row_major(&mut self, layer: LayerId, values: &[f32]) -> Result<(), GridMapError> {
        if values.len() != self.geometry.len() {
            return Err(GridMapError::WrongLength {
                layer: self.layers[layer.0].name.clone(),
                expected: self.geometry.len(),
                got: values.len(),
            });
        }
        let w = self.geometry.width;
        for y in 0..self.geometry.height {
            for (offset, x, len) in self.row_runs(y) {
                let src = y * w + x;
                self.layers[layer.0].data[offset..offset + len]
                    .copy_from_slice(&values[src..src + len]);
            }
        }
        Ok(())
    }

    /// Sets every cell of every layer to unknown.
    pub fn clear_all(&mut self) {
        for layer in &mut self.layers {
            layer.data.fill(f32::NAN);
        }
    }

    /// Moves the map so that its centre is as near to `center` as the lattice allows. Cells in the
    /// overlap of the old and the new window keep their values (nothing is copied: the circular
    /// buffer's start moves); cells that enter the window are unknown.
    pub fn move_to(&mut self, center: Position) -> Shift {
        if !(center.x.is_finite() && center.y.is_finite()) {
            return Shift { x: 0, y: 0 };
        }
        let new_origin = self.geometry.origin_cell_for_center(center);
        let shift = Shift {
            x: new_origin[0] - self.geometry.origin_cell[0],
            y: new_origin[1] - self.geometry.origin_cell[1],
        };
        if shift.x == 0 && shift.y == 0 {
            return shift;
        }
        let (w, h) = (self.geometry.width, self.geometry.height);
        self.geometry.origin_cell = new_origin;
        if shift.x.unsigned_abs() as usize >= w || shift.y.unsigned_abs() as usize >= h {
            self.clear_all();
            self.start = [0, 0];
            return shift;
        }
        // Columns: after the move, logical column x holds what was logical column x + shift.x.
        self.start[0] = (self.start[0] as i64 + shift.x).rem_euclid(w as i64) as usize;
        self.start[1] = (self.start[1] as i64 + shift.y).rem_euclid(h as i64) as usize;
        let new_columns = if shift.x > 0 {
            (w - shift.x as usize)..w
        } else {
            0..(-shift.x) as usize
        };
        let new_rows = if shift.y > 0 {
            (h - shift.y as usize)..h
        } else {
            0..(-shift.y) as usize
        };
        for y in 0..h {
            if new_rows.contains(&y) {
                for (offset, _, len) in self.row_runs(y) {
                    for layer in &mut self.layers {
                        layer.data[offset..offset + len].fill(f32::NAN);
                    }
                }
            } else {
                for x in new_columns.clone() {
                    let offset = self.storage_offset(Index::new(x, y));
                    for layer in &mut self.layers {
                        layer.data[offset] = f32::NAN;
                    }
                }
            }
        }
        shift
    }

    /// A copy of the window of `width x height` cells whose lower-left cell is `min`, clipped to
    /// this map; `None` if the window misses the map entirely. Every layer comes along.
    pub fn submap(&self, min: Index, width: usize, height: usize) -> Option<GridMap> {
        if !self.geometry.contains_index(min) || width == 0 || height == 0 {
            return None;
        }
        let width = width.min(self.geometry.width - min.x);
        let height = height.min(self.geometry.height - min.y);
        let geometry = Geometry {
            resolution_m: self.geometry.resolution_m,
            width,
            height,
            origin_cell: [
                self.geometry.origin_cell[0] + min.x as i64,
                self.geometry.origin_cell[1] + min.y as i64,
            ],
        };
        let layers = self
            .layers
            .iter()
            .map(|layer| {
                let mut data = Vec::with_capacity(width * height);
                for y in 0..height {
                    for x in 0..width {
                        let offset = self.storage_offset(Index::new(min.x + x, min.y + y));
                        data.push(layer.data[offset]);
                    }
                }
                Layer {
                    name: layer.name.clone(),
                    data,
                }
            })
            .collect();
        Some(GridMap {
            geometry,
            start: [0, 0],
            layers,
        })
    }

    /// The submap of the cells whose centres lie in the rectangle spanned by `a` and `b`.
    pub fn submap_at(&self, a: Position, b: Position) -> Option<GridMap> {
        let mut rect = self.geometry.rect_indices(a, b);
        let first = rect.next()?;
        let last = rect.last().unwrap_or(first);
        self.submap(first, last.x - first.x + 1, last.y - first.y + 1)
    }

    /// Builds a map from row-major layers (as decoded from the wire).
    pub fn from_row_major(
        geometry: Geometry,
        layers: Vec<(String, Vec<f32>)>,
    ) -> Result<Self, GridMapError> {
        let mut map = Self::new(geometry, &[])?;
        for (name, values) in layers {
            if values.len() != geometry.len() {
                return Err(GridMapError::WrongLength {
                    layer: name,
                    expected: geometry.len(),
                    got: values.len(),
                });
            }
            if map.has_layer(&name) {
                return Err(GridMapError::DuplicateLayer(name));
            }
            map.layers.push(Layer { name, data: values });
        }
        Ok(map)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry(w: usize, h: usize) -> Geometry {
        Geometry::new(0.1, w, h, Position::new(0.0, 0.0)).unwrap()
    }

    #[test]
    fn index_and_position_round_trip() {
        let g = Geometry::new(0.05, 160, 120, Position::new(-4.0, -3.0)).unwrap();
        assert_eq!(g.origin_cell, [-80, -60]);
        assert_eq!(
            g.index_of(Position::new(-4.0, -3.0)),
            Some(Index::new(0, 0))
        );
        assert_eq!(g.index_of(Position::new(-4.001, -3.0)), None);
        assert_eq!(
            g.index_of(Position::new(3.999, 2.999)),
            Some(Index::new(159, 119))
        );
        assert_eq!(g.index_of(Position::new(4.0, 0.0)), None);
        let p = g.position_of(Index::new(10, 20));
        assert!((p.x - (-4.0 + 0.525)).abs() < 1e-12);
        assert!((p.y - (-3.0 + 1.025)).abs() < 1e-12);
        assert_eq!(g.index_of(p), Some(Index::new(10, 20)));
        assert_eq!(g.index_of(Position::new(f64::NAN, 0.0)), None);
    }

    #[test]
    fn bad_geometry_is_refused() {
        assert!(Geometry::new(0.0, 1, 1, Position::default()).is_err());
        assert!(Geometry::new(0.1, 0, 1, Position::default()).is_err());
        assert!(Geometry::new(0.1, 1, 1, Position::new(f64::INFINITY, 0.0)).is_err());
    }

    #[test]
    fn unknown_is_nan_and_layers_are_named() {
        let mut map = GridMap::new(geometry(4, 3), &["elevation"]).unwrap();
        assert!(map.at("elevation", Index::new(1, 1)).unwrap().is_nan());
        assert_eq!(map.at("slope", Index::new(1, 1)), None);
        assert_eq!(map.at("elevation", Index::new(4, 0)), None);
        assert_eq!(
            map.add_layer("elevation", 0.0),
            Err(GridMapError::DuplicateLayer("elevation".into()))
        );
        map.set_by_name("elevation", Index::new(1, 2), 3.5).unwrap();
        assert_eq!(
            map.at_position("elevation", Position::new(0.15, 0.25)),
            Some(3.5)
        );
        assert!(map.set_by_name("nope", Index::new(0, 0), 1.0).is_err());
    }

    /// Fills a layer with a value that encodes the world lattice cell, so that a test can check
    /// that every cell still holds the value of the world cell it covers.
    fn fill_with_lattice_ids(map: &mut GridMap, id: LayerId) {
        let g = *map.geometry();
        for y in 0..g.height {
            for x in 0..g.width {
                let v = lattice_id(g.origin_cell[0] + x as i64, g.origin_cell[1] + y as i64);
                map.set(id, Index::new(x, y), v);
            }
        }
    }

    fn lattice_id(x: i64, y: i64) -> f32 {
        (x * 1000 + y) as f32
    }

    #[test]
    fn move_to_preserves_overlapping_cells_and_clears_new_ones() {
        let g = Geometry::centered(0.1, 2.0, 1.6, Position::new(0.0, 0.0)).unwrap();
        let mut map = GridMap::new(g, &["a", "b"]).unwrap();
        let a = map.layer_id("a").unwrap();
        fill_with_lattice_ids(&mut map, a);
        let mut centre = Position::new(0.0, 0.0);
        // A walk with moves in every direction, small and large, checked after each step.
        for (dx, dy) in [
            (0.32, 0.0),
            (0.0, -0.51),
            (-0.73, 0.2),
            (0.05, 0.05),
            (1.9, 1.1),
            (-0.3, -1.2),
        ] {
            let before = map.clone();
            centre = Position::new(centre.x + dx, centre.y + dy);
            map.move_to(centre);
            let g = *map.geometry();
            for y in 0..g.height {
                for x in 0..g.width {
                    let cell = [g.origin_cell[0] + x as i64, g.origin_cell[1] + y as i64];
                    let v = map.get(a, Index::new(x, y)).unwrap();
                    match before.geometry().index_of_lattice(cell) {
                        Some(old) => assert_eq!(v.to_bits(), before.get(a, old).unwrap().to_bits()),
                        None => assert!(v.is_nan(), "new cell {cell:?} must be unknown"),
                    }
                }
            }
            // Refill the new cells so the next step checks them too.
            for y in 0..g.height {
                for x in 0..g.width {
                    let i = Index::new(x, y);
                    if map.get(a, i).unwrap().is_nan() {
                        let v =
                            lattice_id(g.origin_cell[0] + x as i64, g.origin_cell[1] + y as i64);
                        map.set(a, i, v);
                    }
                }
            }
        }
        let c = map.geometry().center();
        assert!((c.x - centre.x).abs() <= 0.1 && (c.y - centre.y).abs() <= 0.1);
    }

    #[test]
    fn row_major_round_trip_after_wrap() {
        let mut map = GridMap::new(geometry(5, 4), &["a"]).unwrap();
        map.move_to(Position::new(0.47, 0.33));
        let a = map.layer_id("a").unwrap();
        let values: Vec<f32> = (0..20).map(|v| v as f32).collect();
        map.write_row_major(a, &values).unwrap();
        assert_eq!(map.to_row_major(a), values);
        assert_eq!(map.get(a, Index::new(3, 2)), Some(13.0));
        assert!(map.write_row_major(a, &values[..3]).is_err());
    }

    #[test]
    fn submap_copies_a_window() {
        let mut map = GridMap::new(geometry(6, 5), &["a"]).unwrap();
        let a = map.layer_id("a").unwrap();
        map.move_to(Position::new(0.41, 0.12));
        fill_with_lattice_ids(&mut map, a);
        let sub = map.submap(Index::new(2, 1), 3, 10).unwrap();
        assert_eq!((sub.width(), sub.height()), (3, 4));
        let g = map.geometry();
        assert_eq!(
            sub.geometry().origin_cell,
            [g.origin_cell[0] + 2, g.origin_cell[1] + 1]
        );
        let sa = sub.layer_id("a").unwrap();
        assert_eq!(sub.get(sa, Index::new(1, 2)), map.get(a, Index::new(3, 3)));
        assert!(map.submap(Index::new(6, 0), 1, 1).is_none());
        let by_position = map
            .submap_at(
                g.position_of(Index::new(1, 1)),
                g.position_of(Index::new(2, 3)),
            )
            .unwrap();
        assert_eq!((by_position.width(), by_position.height()), (2, 3));
    }

    #[test]
    fn rectangle_and_circle_iteration() {
        let g = geometry(10, 10);
        let rect: Vec<Index> = g
            .rect_indices(Position::new(0.21, 0.3), Position::new(0.49, 0.0))
            .collect();
        // Centres 0.25, 0.35, 0.45 in x; 0.05, 0.15, 0.25 in y.
        assert_eq!(rect.len(), 9);
        assert_eq!(rect[0], Index::new(2, 0));
        assert_eq!(rect[8], Index::new(4, 2));
        assert_eq!(
            g.rect_indices(Position::new(-5.0, -5.0), Position::new(-4.0, -4.0))
                .count(),
            0
        );
        assert_eq!(
            g.rect_indices(Position::new(-5.0, -5.0), Position::new(50.0, 50.0))
                .count(),
            100
        );
        let circle: Vec<Index> = g.circle_indices(Position::new(0.5, 0.5), 0.1).collect();
        // Centres within 0.1 m of a cell corner: the four cells around it.
        assert_eq!(circle.len(), 4);
        let disc = g.circle_indices(Position::new(0.55, 0.55), 0.2).count();
        // Cell (5,5) and the centres at distance 0.1 and 0.1*sqrt(2) and 0.2: 1 + 4 + 4 + 4.
        assert_eq!(disc, 13);
    }

    #[test]
    fn line_iteration_is_a_connected_supercover() {
        let g = geometry(20, 20);
        let line = g.line_indices(Position::new(0.05, 0.05), Position::new(1.55, 0.85));
        assert_eq!(line.first(), Some(&Index::new(0, 0)));
        assert_eq!(line.last(), Some(&Index::new(15, 8)));
        for pair in line.windows(2) {
            let dx = pair[0].x.abs_diff(pair[1].x);
            let dy = pair[0].y.abs_diff(pair[1].y);
            assert_eq!(dx + dy, 1, "steps are 4-connected: {pair:?}");
        }
        let reverse = g.line_indices(Position::new(1.55, 0.85), Position::new(0.05, 0.05));
        assert_eq!(reverse.first(), Some(&Index::new(15, 8)));
        // Clipped: a line that leaves the map yields only its inside cells.
        let clipped = g.line_indices(Position::new(1.95, 1.0), Position::new(3.0, 1.0));
        assert_eq!(clipped, vec![Index::new(19, 10)]);
    }
}
