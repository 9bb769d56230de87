//! Recording to a Rerun file (`--record FILE.rrd`): the global map's layers, robot poses, paths,
//! probe requests and results with their force profiles, on the `mission_time` timeline (the
//! robots' stamps, so a simulated run records the same timeline every time).
//!
//! Entity paths:
//! - `map/traversability`, `map/planning`: grid maps (`rerun::GridMap`, the paper's colours) of
//!   the known window of the global map, placed in the world frame, at most once per mission
//!   second; `map/elevation` (f32 image) the same window; `map/window` gives its world box.
//! - `robots/{id}/pose` (transform and point), `robots/{id}/path` (line strip).
//! - `probes/{id}/{probe}/force` (scalars over the push), `log` (text).

use protocol::{LocalMap, Plan, ProbeRequest, ProbeResult, RobotId, RobotPose, RobotStatus};

use crate::global_map::PLANNING;
use crate::state::{Station, ToRobot};

const TIMELINE: &str = "mission_time";
/// Mission seconds between two map images.
const MAP_INTERVAL_S: f64 = 1.0;

pub struct Recorder {
    rec: rerun::RecordingStream,
    last_map_s: Option<f64>,
}

/// A decoded robot message that the recording shows.
pub trait Recordable {
    fn record(
        &self,
        id: &RobotId,
        rec: &rerun::RecordingStream,
    ) -> rerun::RecordingStreamResult<()>;
    fn stamp_s(&self) -> f64;
}

impl Recorder {
    pub fn create(path: &std::path::Path) -> anyhow::Result<Self> {
        let rec = rerun::RecordingStreamBuilder::new("terraprobe").save(path)?;
        Ok(Self {
            rec,
            last_map_s: None,
        })
    }

    fn warn(result: rerun::RecordingStreamResult<()>) {
        if let Err(e) = result {
            tracing::warn!("recording: {e}");
        }
    }

    pub fn message<M: Recordable>(&mut self, id: &RobotId, message: &M) {
        self.rec.set_duration_secs(TIMELINE, message.stamp_s());
        Self::warn(message.record(id, &self.rec));
    }

    /// After a registration: the map's known window, at most once per mission second.
    pub fn map(&mut self, _id: &RobotId, station: &Station) {
        let time_s = station.time_s();
        if self.last_map_s.is_some_and(|t| time_s - t < MAP_INTERVAL_S) {
            return;
        }
        self.last_map_s = Some(time_s);
        self.rec.set_duration_secs(TIMELINE, time_s);
        Self::warn(self.log_map(station));
    }

    fn log_map(&self, station: &Station) -> rerun::RecordingStreamResult<()> {
        let map = station.map();
        let rect = map.known_rect();
        if rect.is_empty() {
            return Ok(());
        }
        let grid = map.grid();
        let g = grid.geometry();
        let size = [rect.width as u32, rect.height as u32];
        // Image rows run top-down, map rows bottom-up: flip.
        let window = |layer: &str| -> Option<Vec<f32>> {
            let id = grid.layer_id(layer)?;
            let values = grid.storage(id);
            let mut out = Vec::with_capacity(rect.width * rect.height);
            for y in (rect.y0..rect.y0 + rect.height).rev() {
                out.extend_from_slice(
                    &values[y * g.width + rect.x0..y * g.width + rect.x0 + rect.width],
                );
            }
            Some(out)
        };
        let o = g.origin();
        let (x0, y0) = (
            o.x + rect.x0 as f64 * g.resolution_m,
            o.y + rect.y0 as f64 * g.resolution_m,
        );
        // Grid maps in the 3D view: rows from the lower-left corner up (as ROS grids), the
        // paper's colours, placed at the window's world position.
        for layer in [terrain::traversability::TRAVERSABILITY, PLANNING] {
            let Some(id) = grid.layer_id(layer) else {
                continue;
            };
            let values = grid.storage(id);
            let mut rgb = Vec::with_capacity(rect.width * rect.height * 3);
            for y in rect.y0..rect.y0 + rect.height {
                let row = &values[y * g.width + rect.x0..y * g.width + rect.x0 + rect.width];
                rgb.extend(row.iter().flat_map(|&t| colour(t)));
            }
            let format = rerun::components::ImageFormat::from_color_model(
                size,
                rerun::ColorModel::RGB,
                rerun::ChannelDatatype::U8,
            );
            self.rec.log(
                format!("map/{layer}"),
                &rerun::GridMap::new(rgb, format, g.resolution_m as f32)
                    .with_translation([x0 as f32, y0 as f32, 0.0]),
            )?;
        }
        if let Some(values) = window(terrain::elevation::ELEVATION) {
            let image = rerun::Image::from_elements(&values, size, rerun::ColorModel::L);
            self.rec.log("map/elevation", &image)?;
        }
        let text = format!(
            "known window: x [{x0:.2}, {:.2}] m, y [{y0:.2}, {:.2}] m, {} x {} cells, map seq {}",
            x0 + rect.width as f64 * g.resolution_m,
            y0 + rect.height as f64 * g.resolution_m,
            rect.width,
            rect.height,
            map.seq()
        );
        self.rec.log("map/window", &rerun::TextDocument::new(text))
    }

    /// A message to a robot: paths as line strips, the rest in the log.
    pub fn command(&mut self, id: &RobotId, message: &ToRobot, station: &Station) {
        let time_s = station.robot(id).map_or(0.0, |r| r.time_s);
        self.rec.set_duration_secs(TIMELINE, time_s);
        let result = match message {
            ToRobot::Path(update) => match &update.plan {
                Plan::Planned { waypoints, .. } => {
                    let strip: Vec<[f32; 3]> = waypoints
                        .iter()
                        .map(|&[x, y]| [x as f32, y as f32, 0.05])
                        .collect();
                    self.rec.log(
                        format!("robots/{id}/path"),
                        &rerun::LineStrips3D::new([strip]),
                    )
                }
                Plan::NoPath { reason } => self
                    .rec
                    .log(format!("robots/{id}/path"), &rerun::Clear::flat())
                    .and_then(|()| {
                        self.rec.log(
                            "log",
                            &rerun::TextLog::new(format!("no path for {id}: {reason}"))
                                .with_level(rerun::TextLogLevel::WARN),
                        )
                    }),
                _ => Ok(()),
            },
            ToRobot::Goal(goal) => self.rec.log(
                format!("robots/{id}/goal"),
                &rerun::Points3D::new([[goal.x_m as f32, goal.y_m as f32, 0.0]])
                    .with_radii([goal.tolerance_m as f32]),
            ),
            ToRobot::Stop(stop) => self.rec.log(
                "log",
                &rerun::TextLog::new(format!("{id}: stop = {} ({})", stop.stop, stop.reason)),
            ),
            ToRobot::Decision(d) => self.rec.log(
                "log",
                &rerun::TextLog::new(format!(
                    "{id}: probe {} approved = {} by {:?}",
                    d.probe_id, d.approved, d.decided_by
                )),
            ),
            ToRobot::Override(o) => self.rec.log(
                "log",
                &rerun::TextLog::new(format!(
                    "{id}: {} overrode region {}: {:?}",
                    o.operator, o.region_id, o.verdict
                ))
                .with_level(rerun::TextLogLevel::WARN),
            ),
            ToRobot::Fence(f) => self.rec.log(
                "log",
                &rerun::TextLog::new(format!(
                    "{id}: fence keep_in {:?}, {} keep-out zones",
                    f.keep_in,
                    f.keep_out.len()
                )),
            ),
        };
        Self::warn(result);
    }

    pub fn flush(&mut self) {
        if let Err(e) = self.rec.flush_blocking() {
            tracing::warn!("recording: flush failed: {e}");
        }
    }
}

/// The paper's colours: red `T = 0`, brown `(0, 0.5]`, dark green `(0.5, 1)`, green `T = 1`;
/// unknown grey.
fn colour(t: f32) -> [u8; 3] {
    terrain::traversability::Band::rgb_of(t)
}

impl Recordable for RobotPose {
    fn stamp_s(&self) -> f64 {
        self.stamp_s
    }

    fn record(
        &self,
        id: &RobotId,
        rec: &rerun::RecordingStream,
    ) -> rerun::RecordingStreamResult<()> {
        let rotation = rerun::RotationAxisAngle::new(
            (0.0, 0.0, 1.0),
            rerun::Angle::from_radians(self.heading_rad as f32),
        );
        let translation = [self.x_m as f32, self.y_m as f32, self.z_m as f32];
        rec.log(
            format!("robots/{id}/pose"),
            &rerun::Transform3D::from_translation_rotation(translation, rotation),
        )?;
        rec.log(
            format!("robots/{id}/position"),
            &rerun::Points3D::new([translation]),
        )?;
        rec.log(
            format!("robots/{id}/speed_mps"),
            &rerun::Scalars::single(self.forward_speed_mps),
        )
    }
}

impl Recordable for LocalMap {
    fn stamp_s(&self) -> f64 {
        self.stamp_s
    }

    /// The local map itself is not recorded; the global map it was fused into is.
    fn record(&self, _: &RobotId, _: &rerun::RecordingStream) -> rerun::RecordingStreamResult<()> {
        Ok(())
    }
}

impl Recordable for protocol::ProbeUnreachable {
    fn stamp_s(&self) -> f64 {
        self.stamp_s
    }

    fn record(
        &self,
        id: &RobotId,
        rec: &rerun::RecordingStream,
    ) -> rerun::RecordingStreamResult<()> {
        rec.log(
            "log",
            &rerun::TextLog::new(format!(
                "{id}: cannot probe region {} at ({:.2}, {:.2}): {}; it avoids that ground",
                self.region_id, self.target_x_m, self.target_y_m, self.reason
            ))
            .with_level(rerun::TextLogLevel::WARN),
        )
    }
}

impl Recordable for ProbeRequest {
    fn stamp_s(&self) -> f64 {
        self.stamp_s
    }

    fn record(
        &self,
        id: &RobotId,
        rec: &rerun::RecordingStream,
    ) -> rerun::RecordingStreamResult<()> {
        let mut outline: Vec<[f32; 3]> = self
            .outline_m
            .iter()
            .map(|&[x, y]| [x as f32, y as f32, 0.02])
            .collect();
        if let Some(&first) = outline.first() {
            outline.push(first);
        }
        rec.log(
            format!("probes/{id}/{}/region", self.probe_id),
            &rerun::LineStrips3D::new([outline]),
        )?;
        rec.log(
            format!("probes/{id}/{}/target", self.probe_id),
            &rerun::Points3D::new([[self.target_x_m as f32, self.target_y_m as f32, 0.0]]),
        )?;
        rec.log(
            "log",
            &rerun::TextLog::new(format!(
                "{id} requests probe {} of region {} ({:?}, {:.2} m2)",
                self.probe_id, self.region_id, self.class, self.area_m2
            )),
        )
    }
}

impl Recordable for ProbeResult {
    fn stamp_s(&self) -> f64 {
        self.stamp_s
    }

    /// The force profile as a time series over the push, ending at the result's stamp.
    fn record(
        &self,
        id: &RobotId,
        rec: &rerun::RecordingStream,
    ) -> rerun::RecordingStreamResult<()> {
        let path = format!("probes/{id}/{}/force_n", self.probe_id);
        let n = self.force_samples_n.len();
        for (i, &f) in self.force_samples_n.iter().enumerate() {
            let t = self.stamp_s - (n - 1 - i) as f64 / self.sample_rate_hz;
            rec.set_duration_secs(TIMELINE, t.max(0.0));
            rec.log(path.as_str(), &rerun::Scalars::single(f64::from(f)))?;
        }
        rec.set_duration_secs(TIMELINE, self.stamp_s);
        rec.log(
            format!("probes/{id}/{}/f_hard_n", self.probe_id),
            &rerun::Scalars::single(self.f_hard_n),
        )?;
        rec.log(
            "log",
            &rerun::TextLog::new(format!(
                "{id} probe {}: F_ext {:.1} N, F_hard {:.1} N, C = {:.2}, {:?}",
                self.probe_id, self.f_ext_n, self.f_hard_n, self.collapsibility, self.verdict
            )),
        )
    }
}

impl Recordable for RobotStatus {
    fn stamp_s(&self) -> f64 {
        self.stamp_s
    }

    fn record(
        &self,
        id: &RobotId,
        rec: &rerun::RecordingStream,
    ) -> rerun::RecordingStreamResult<()> {
        rec.log(
            format!("robots/{id}/status"),
            &rerun::TextDocument::new(format!("{:?}: {}", self.mode, self.reason)),
        )
    }
}
