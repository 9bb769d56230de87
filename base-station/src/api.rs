//! The console's HTTP + WebSocket API (axum), as documented in `docs/console-api.md`, and the
//! embedded console (`web/`).
//!
//! Access: bound to loopback, writes need no token; bound anywhere else the base refuses to
//! start without one ([`check_access`]), and then every write carries `Authorization: Bearer`,
//! and reads and the WebSocket carry it too (or `?token=`, since browsers cannot set headers on
//! a WebSocket). Writes must be `Content-Type: application/json`, and a browser's `Origin` must
//! be the console's own: together these keep another web page, which can make a browser post
//! a form to 127.0.0.1, from driving the robot (a cross-site JSON post needs a CORS preflight
//! that we never grant).

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Instant;

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{DefaultBodyLimit, Path, RawQuery, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use protocol::{LocalMap, MapLayer, ProbeId, Quantisation, RobotId, Verdict};
use serde_json::{Map, Value, json};
use tokio::net::TcpListener;
use tokio::sync::{broadcast, watch};

use crate::config::PolicyMode;
use crate::global_map::CellRect;
use crate::hub::Hub;
use crate::state::MissionError;

/// The largest request body accepted.
pub const MAX_BODY_BYTES: usize = 16 * 1024;

const INDEX_HTML: &str = include_str!("../../web/index.html");
const APP_JS: &str = include_str!("../../web/app.js");
const STYLE_CSS: &str = include_str!("../../web/style.css");

/// Refuses a non-loopback bind without a token: the console drives robots.
pub fn check_access(addr: SocketAddr, token: Option<&str>) -> anyhow::Result<()> {
    let has_token = token.is_some_and(|t| !t.is_empty());
    if !addr.ip().is_loopback() && !has_token {
        anyhow::bail!(
            "refusing to serve the console on {addr}, which is not a loopback address, without an \
             access token: pass --token (or set TERRAPROBE_TOKEN), or bind 127.0.0.1"
        );
    }
    Ok(())
}

#[derive(Clone)]
pub struct AppState {
    hub: Arc<Hub>,
    token: Option<Arc<str>>,
    closing: watch::Receiver<bool>,
}

/// Serves the console on `listener` until `shutdown` completes. Open WebSockets are closed on
/// shutdown so that the server can finish.
pub async fn run(
    listener: TcpListener,
    hub: Arc<Hub>,
    token: Option<String>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let addr = listener.local_addr()?;
    check_access(addr, token.as_deref())?;
    let (closing_tx, closing) = watch::channel(false);
    let state = AppState {
        hub,
        token: token.filter(|t| !t.is_empty()).map(Arc::from),
        closing,
    };
    tracing::info!(%addr, token = state.token.is_some(), "console on http://{addr}/");
    axum::serve(listener, router(state))
        .with_graceful_shutdown(async move {
            shutdown.await;
            let _ = closing_tx.send(true);
        })
        .await?;
    Ok(())
}

pub fn router(state: AppState) -> Router {
    Router::new()
        .route(
            "/",
            get(|| async { static_file(INDEX_HTML, "text/html; charset=utf-8") }),
        )
        .route(
            "/index.html",
            get(|| async { static_file(INDEX_HTML, "text/html; charset=utf-8") }),
        )
        .route(
            "/app.js",
            get(|| async { static_file(APP_JS, "text/javascript; charset=utf-8") }),
        )
        .route(
            "/style.css",
            get(|| async { static_file(STYLE_CSS, "text/css; charset=utf-8") }),
        )
        .route("/api/v1/health", get(health))
        .route("/api/v1/snapshot", get(snapshot))
        .route("/api/v1/map", get(map))
        .route("/api/v1/ws", get(ws))
        .route("/api/v1/robots/{id}/goal", post(goal))
        .route("/api/v1/robots/{id}/stop", post(stop))
        .route("/api/v1/robots/{id}/resume", post(resume))
        .route("/api/v1/probes/{probe_id}/approve", post(approve))
        .route("/api/v1/probes/{probe_id}/deny", post(deny))
        .route("/api/v1/probes/{probe_id}/override", post(override_probe))
        .route("/api/v1/policy", post(policy))
        .route("/api/v1/map/save", post(map_save))
        .fallback(|| async { ApiError::new(StatusCode::NOT_FOUND, "no such route") })
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .with_state(state)
}

fn static_file(body: &'static str, content_type: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

// ----- Errors -----

/// `{"error": "..."}` with its status.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    message: String,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
        }
    }
    fn bad(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, message)
    }
    fn invalid(message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNPROCESSABLE_ENTITY, message)
    }
}

/// Requests refused (any 4xx or 5xx answer of ours), for `/api/v1/health`.
static REFUSED: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// How many requests the console API has refused since the process started.
pub fn refused_requests() -> u64 {
    REFUSED.load(std::sync::atomic::Ordering::Relaxed)
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let n = REFUSED.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        // Every refusal is counted; the first ones and then every power of two are logged, so
        // that a misbehaving client cannot flood the log.
        if n <= 16 || n.is_power_of_two() {
            tracing::info!(
                status = self.status.as_u16(),
                refused = n,
                "API request refused: {}",
                self.message
            );
        } else {
            tracing::debug!(
                status = self.status.as_u16(),
                refused = n,
                "API request refused: {}",
                self.message
            );
        }
        (self.status, Json(json!({"error": self.message}))).into_response()
    }
}

impl From<MissionError> for ApiError {
    fn from(e: MissionError) -> Self {
        let status = match e {
            MissionError::NotFound(_) => StatusCode::NOT_FOUND,
            MissionError::Conflict(_) => StatusCode::CONFLICT,
            MissionError::Invalid(_) => StatusCode::UNPROCESSABLE_ENTITY,
        };
        Self::new(status, e.to_string())
    }
}

type ApiResult = Result<Json<Value>, ApiError>;

fn ok(extra: Value) -> ApiResult {
    let mut body = json!({"ok": true});
    if let (Some(b), Value::Object(extra)) = (body.as_object_mut(), extra) {
        b.extend(extra);
    }
    Ok(Json(body))
}

// ----- Access -----

/// Compares without an early exit, so that the time taken does not tell how much of a guess
/// was right.
fn same_token(a: &str, b: &str) -> bool {
    a.len() == b.len()
        && a.bytes()
            .zip(b.bytes())
            .fold(0u8, |acc, (x, y)| acc | (x ^ y))
            == 0
}

fn bearer(headers: &HeaderMap) -> Option<&str> {
    headers
        .get(header::AUTHORIZATION)?
        .to_str()
        .ok()?
        .strip_prefix("Bearer ")
}

fn query_param(query: Option<&str>, name: &str) -> Vec<String> {
    query
        .unwrap_or("")
        .split('&')
        .filter_map(|pair| {
            let (k, v) = pair.split_once('=').unwrap_or((pair, ""));
            (percent_decode(k) == name).then(|| percent_decode(v))
        })
        .collect()
}

fn percent_decode(s: &str) -> String {
    let hex = |b: u8| (b as char).to_digit(16).map(|d| d as u8);
    let bytes = s.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        match bytes[i] {
            b'+' => out.push(b' '),
            b'%' if i + 2 < bytes.len() => match (hex(bytes[i + 1]), hex(bytes[i + 2])) {
                (Some(hi), Some(lo)) => {
                    out.push(hi << 4 | lo);
                    i += 2;
                }
                _ => out.push(b'%'),
            },
            b => out.push(b),
        }
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

impl AppState {
    /// Writes: the bearer header only.
    fn check_write(&self, headers: &HeaderMap) -> Result<(), ApiError> {
        check_origin(headers)?;
        match &self.token {
            None => Ok(()),
            Some(t) if bearer(headers).is_some_and(|b| same_token(b, t)) => Ok(()),
            Some(_) => Err(ApiError::new(
                StatusCode::UNAUTHORIZED,
                "this write needs the access token: Authorization: Bearer <token>",
            )),
        }
    }

    /// Reads and the WebSocket: the bearer header or `?token=`.
    fn check_read(&self, headers: &HeaderMap, query: Option<&str>) -> Result<(), ApiError> {
        match &self.token {
            None => Ok(()),
            Some(t)
                if bearer(headers).is_some_and(|b| same_token(b, t))
                    || query_param(query, "token").iter().any(|q| same_token(q, t)) =>
            {
                Ok(())
            }
            Some(_) => Err(ApiError::new(
                StatusCode::UNAUTHORIZED,
                "this read needs the access token: Authorization: Bearer <token> or ?token=",
            )),
        }
    }
}

/// A browser's `Origin` must name this server (same host and port as `Host`); a request
/// without one (curl, tests, the robot's tools) passes.
fn check_origin(headers: &HeaderMap) -> Result<(), ApiError> {
    let Some(origin) = headers.get(header::ORIGIN) else {
        return Ok(());
    };
    let origin = origin.to_str().unwrap_or("");
    let host = headers
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .unwrap_or("");
    let origin_host = origin
        .split_once("://")
        .map_or("", |(_, rest)| rest.trim_end_matches('/'));
    if !host.is_empty() && origin_host.eq_ignore_ascii_case(host) {
        Ok(())
    } else {
        Err(ApiError::new(
            StatusCode::FORBIDDEN,
            format!("origin {origin:?} is not this console's ({host})"),
        ))
    }
}

// ----- Bodies -----

/// The JSON object of a write: size (413), media type (415), syntax and shape (400), and no
/// fields beyond `allowed` (400, which catches typos such as `"tolerance"`).
fn body_object(
    headers: &HeaderMap,
    body: Result<Bytes, BytesRejection>,
    allowed: &[&str],
) -> Result<Map<String, Value>, ApiError> {
    let body = body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                format!("body is larger than {MAX_BODY_BYTES} bytes"),
            )
        } else {
            ApiError::bad(format!("could not read the body: {e}"))
        }
    })?;
    let media = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let is_json = media
        .split(';')
        .next()
        .is_some_and(|m| m.trim().eq_ignore_ascii_case("application/json"));
    if !(is_json || media.is_empty() && body.is_empty()) {
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            format!("Content-Type must be application/json, got {media:?}"),
        ));
    }
    if body.iter().all(u8::is_ascii_whitespace) {
        return Ok(Map::new());
    }
    let value: Value =
        serde_json::from_slice(&body).map_err(|e| ApiError::bad(format!("malformed JSON: {e}")))?;
    let Value::Object(object) = value else {
        return Err(ApiError::bad("the body must be a JSON object"));
    };
    if let Some(unknown) = object.keys().find(|k| !allowed.contains(&k.as_str())) {
        return Err(ApiError::bad(format!(
            "unknown field {unknown:?}; allowed: {allowed:?}"
        )));
    }
    Ok(object)
}

/// A finite number. JSON has no NaN; a string spelling one (`"NaN"`, `"Infinity"`) is answered
/// with 422 rather than a type error, since that is what the sender meant.
fn number(body: &Map<String, Value>, field: &str) -> Result<Option<f64>, ApiError> {
    match body.get(field) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::Number(n)) => match n.as_f64() {
            Some(v) if v.is_finite() => Ok(Some(v)),
            _ => Err(ApiError::invalid(format!(
                "{field} must be a finite number, got {n}"
            ))),
        },
        Some(Value::String(s)) if s.trim().parse::<f64>().is_ok_and(|v| !v.is_finite()) => Err(
            ApiError::invalid(format!("{field} must be a finite number, got {s:?}")),
        ),
        Some(other) => Err(ApiError::bad(format!(
            "{field} must be a number, got {other}"
        ))),
    }
}

fn required_number(body: &Map<String, Value>, field: &str) -> Result<f64, ApiError> {
    number(body, field)?.ok_or_else(|| ApiError::bad(format!("{field} is missing")))
}

fn string<'a>(body: &'a Map<String, Value>, field: &str) -> Result<Option<&'a str>, ApiError> {
    match body.get(field) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::String(s)) => Ok(Some(s)),
        Some(other) => Err(ApiError::bad(format!(
            "{field} must be a string, got {other}"
        ))),
    }
}

/// A short text for people: at most 256 bytes, no control characters.
fn text<'a>(
    body: &'a Map<String, Value>,
    field: &str,
    default: &'a str,
) -> Result<&'a str, ApiError> {
    let s = string(body, field)?.unwrap_or(default);
    if s.len() > protocol::validate::MAX_TEXT_LEN || s.chars().any(char::is_control) {
        return Err(ApiError::invalid(format!(
            "{field} must be at most {} bytes of printable text",
            protocol::validate::MAX_TEXT_LEN
        )));
    }
    Ok(s)
}

fn robot_id(id: &str) -> Result<RobotId, ApiError> {
    RobotId::new(id)
        .map_err(|e| ApiError::new(StatusCode::NOT_FOUND, format!("unknown robot {id:?} ({e})")))
}

fn probe_id(id: &str) -> Result<ProbeId, ApiError> {
    id.parse::<u64>().map(ProbeId).map_err(|_| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            format!("unknown probe {id:?} (probe ids are whole numbers)"),
        )
    })
}

fn optional_robot(body: &Map<String, Value>) -> Result<Option<RobotId>, ApiError> {
    string(body, "robot")?.map(robot_id).transpose()
}

// ----- Reads -----

async fn health(
    State(app): State<AppState>,
    headers: HeaderMap,
    RawQuery(q): RawQuery,
) -> ApiResult {
    app.check_read(&headers, q.as_deref())?;
    let counters = app.hub.station().counters_json();
    ok(json!({
        "version": env!("CARGO_PKG_VERSION"),
        "protocol": protocol::PROTOCOL_VERSION,
        "uptime_s": app.hub.started.elapsed().as_secs_f64(),
        "counters": counters,
        "api_refused": refused_requests(),
        "ws_map_latency": app.hub.latency_json(),
        "heap_bytes": crate::heap_bytes(),
    }))
}

async fn snapshot(
    State(app): State<AppState>,
    headers: HeaderMap,
    RawQuery(q): RawQuery,
) -> ApiResult {
    app.check_read(&headers, q.as_deref())?;
    Ok(Json(app.hub.station().snapshot_json(Instant::now())))
}

/// The global map's layers in the binary map format: the named layers (all if none), over the
/// window `x0, y0, width, height` (cells) if given, else over the known cells.
async fn map(
    State(app): State<AppState>,
    headers: HeaderMap,
    RawQuery(q): RawQuery,
) -> Result<Response, ApiError> {
    app.check_read(&headers, q.as_deref())?;
    let q = q.as_deref();
    let window_param = |name: &str| -> Result<Option<usize>, ApiError> {
        query_param(q, name)
            .first()
            .map(|v| {
                v.parse::<usize>().map_err(|_| {
                    ApiError::bad(format!("{name} must be a whole number of cells, got {v:?}"))
                })
            })
            .transpose()
    };
    let window = [
        window_param("x0")?,
        window_param("y0")?,
        window_param("width")?,
        window_param("height")?,
    ];
    let names = query_param(q, "layer");
    let map = tokio::task::block_in_place(|| {
        let station = app.hub.station();
        let global = station.map();
        let grid = global.grid();
        let g = *grid.geometry();
        let rect = match window {
            [Some(x0), Some(y0), Some(width), Some(height)] => {
                if width == 0 || height == 0 || x0 + width > g.width || y0 + height > g.height {
                    return Err(ApiError::invalid(format!(
                        "window {x0}, {y0}, {width} x {height} is not inside the {} x {} cell map",
                        g.width, g.height
                    )));
                }
                CellRect {
                    x0,
                    y0,
                    width,
                    height,
                }
            }
            [None, None, None, None] if global.known_rect().is_empty() => CellRect {
                x0: 0,
                y0: 0,
                width: 1,
                height: 1,
            },
            [None, None, None, None] => global.known_rect(),
            _ => {
                return Err(ApiError::bad(
                    "give all of x0, y0, width and height, or none",
                ));
            }
        };
        let all: Vec<String> = grid.layer_names().map(str::to_owned).collect();
        let names = if names.is_empty() { all.clone() } else { names };
        let mut layers = Vec::with_capacity(names.len());
        for name in &names {
            let id = grid.layer_id(name).ok_or_else(|| {
                ApiError::bad(format!("unknown layer {name:?}; the layers are {all:?}"))
            })?;
            let values = grid.storage(id);
            let mut window = Vec::with_capacity(rect.width * rect.height);
            for y in rect.y0..rect.y0 + rect.height {
                window.extend_from_slice(
                    &values[y * g.width + rect.x0..y * g.width + rect.x0 + rect.width],
                );
            }
            layers.push(MapLayer {
                name: name.clone(),
                quantisation: quantisation(name),
                values: window,
            });
        }
        let o = g.origin();
        Ok(LocalMap {
            seq: global.seq(),
            stamp_s: station.time_s(),
            capture_pose: None,
            resolution_m: g.resolution_m,
            origin_x_m: o.x + rect.x0 as f64 * g.resolution_m,
            origin_y_m: o.y + rect.y0 as f64 * g.resolution_m,
            width: rect.width as u32,
            height: rect.height as u32,
            layers,
        })
    })?;
    let bytes = tokio::task::block_in_place(|| protocol::encode(&map));
    Ok((
        [
            (header::CONTENT_TYPE, "application/x-terraprobe-map"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        bytes,
    )
        .into_response())
}

/// How precisely each layer travels to the console.
fn quantisation(layer: &str) -> Quantisation {
    use terrain::elevation::ELEVATION;
    use terrain::slope::{ROUGHNESS, SLOPE};
    use terrain::step::STEP;
    match layer {
        l if l.ends_with("_variance") => Quantisation::VARIANCE,
        ELEVATION => Quantisation::ELEVATION,
        SLOPE => Quantisation::Linear { step: 0.001 },
        ROUGHNESS => Quantisation::Linear { step: 0.0005 },
        STEP => Quantisation::Linear { step: 0.002 },
        _ => Quantisation::UNIT_INTERVAL,
    }
}

async fn ws(
    State(app): State<AppState>,
    headers: HeaderMap,
    RawQuery(q): RawQuery,
    upgrade: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    app.check_read(&headers, q.as_deref())?;
    check_origin(&headers)?;
    Ok(upgrade.on_upgrade(move |socket| ws_session(socket, app)))
}

/// The snapshot first, then every update; a client that falls behind gets a fresh snapshot.
async fn ws_session(mut socket: WebSocket, mut app: AppState) {
    // Subscribe before the snapshot, so that nothing between the two is lost (a duplicate is
    // harmless: every message carries the full state of what it is about).
    let mut updates = app.hub.subscribe();
    let snapshot = |app: &AppState| {
        Message::Text(
            app.hub
                .station()
                .snapshot_json(Instant::now())
                .to_string()
                .into(),
        )
    };
    if socket.send(snapshot(&app)).await.is_err() {
        return;
    }
    loop {
        tokio::select! {
            update = updates.recv() => match update {
                Ok(message) => {
                    if socket.send(Message::Text(message.text.as_ref().into())).await.is_err() {
                        break;
                    }
                    if let Some(received) = message.map_received {
                        app.hub.record_latency(received);
                    }
                }
                Err(broadcast::error::RecvError::Lagged(_)) => {
                    if socket.send(snapshot(&app)).await.is_err() {
                        break;
                    }
                }
                Err(broadcast::error::RecvError::Closed) => break,
            },
            incoming = socket.recv() => match incoming {
                Some(Ok(Message::Close(_))) | Some(Err(_)) | None => break,
                Some(Ok(_)) => {}
            },
            _ = app.closing.changed() => break,
        }
    }
    let _ = socket.send(Message::Close(None)).await;
}

// ----- Writes -----

async fn goal(
    State(app): State<AppState>,
    headers: HeaderMap,
    Path(id): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult {
    app.check_write(&headers)?;
    let body = body_object(&headers, body, &["x_m", "y_m", "tolerance_m"])?;
    let id = robot_id(&id)?;
    let (x_m, y_m) = (
        required_number(&body, "x_m")?,
        required_number(&body, "y_m")?,
    );
    let tolerance_m = number(&body, "tolerance_m")?.unwrap_or(0.3);
    if !(tolerance_m > 0.0 && tolerance_m <= 100.0) {
        return Err(ApiError::invalid(format!(
            "tolerance_m must be in (0, 100] m, got {tolerance_m}"
        )));
    }
    tokio::task::block_in_place(|| app.hub.apply(|s| s.set_goal(&id, x_m, y_m, tolerance_m)))?;
    let goal = app.hub.station().robot(&id).and_then(|r| r.goal.clone());
    ok(json!({"goal_id": goal.map(|g| g.goal_id)}))
}

async fn stop(
    State(app): State<AppState>,
    headers: HeaderMap,
    Path(id): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult {
    app.check_write(&headers)?;
    let body = body_object(&headers, body, &["reason"])?;
    let id = robot_id(&id)?;
    let reason = text(&body, "reason", "operator")?;
    app.hub.apply(|s| s.set_stopped(&id, true, reason))?;
    ok(json!({}))
}

async fn resume(
    State(app): State<AppState>,
    headers: HeaderMap,
    Path(id): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult {
    app.check_write(&headers)?;
    body_object(&headers, body, &[])?;
    let id = robot_id(&id)?;
    tokio::task::block_in_place(|| app.hub.apply(|s| s.set_stopped(&id, false, "")))?;
    ok(json!({}))
}

async fn decide(
    app: AppState,
    headers: HeaderMap,
    id: String,
    body: Result<Bytes, BytesRejection>,
    approved: bool,
) -> ApiResult {
    app.check_write(&headers)?;
    let body = body_object(&headers, body, &["robot"])?;
    let probe = probe_id(&id)?;
    let robot = optional_robot(&body)?;
    app.hub
        .apply(|s| s.decide_probe(robot.as_ref(), probe, approved))?;
    ok(json!({}))
}

async fn approve(
    State(app): State<AppState>,
    headers: HeaderMap,
    Path(id): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult {
    decide(app, headers, id, body, true).await
}

async fn deny(
    State(app): State<AppState>,
    headers: HeaderMap,
    Path(id): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult {
    decide(app, headers, id, body, false).await
}

async fn override_probe(
    State(app): State<AppState>,
    headers: HeaderMap,
    Path(id): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult {
    app.check_write(&headers)?;
    let body = body_object(&headers, body, &["verdict", "robot", "operator"])?;
    let probe = probe_id(&id)?;
    let verdict = match string(&body, "verdict")? {
        Some("traversable") => Verdict::Traversable,
        Some("impassable") => Verdict::Impassable,
        Some(other) => {
            return Err(ApiError::invalid(format!(
                "verdict must be \"traversable\" or \"impassable\", got {other:?}"
            )));
        }
        None => return Err(ApiError::bad("verdict is missing")),
    };
    let robot = optional_robot(&body)?;
    let operator = text(&body, "operator", "operator")?;
    if operator.is_empty() || operator.len() > protocol::validate::MAX_NAME_LEN {
        return Err(ApiError::invalid(format!(
            "operator must be 1 to {} bytes",
            protocol::validate::MAX_NAME_LEN
        )));
    }
    tokio::task::block_in_place(|| {
        app.hub
            .apply(|s| s.override_probe(robot.as_ref(), probe, verdict, operator))
    })?;
    ok(json!({}))
}

async fn policy(
    State(app): State<AppState>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult {
    app.check_write(&headers)?;
    let body = body_object(&headers, body, &["mode", "timeout_s"])?;
    let mode = match string(&body, "mode")? {
        Some("auto") => PolicyMode::Auto,
        Some("ask") => PolicyMode::Ask,
        Some("deny") => PolicyMode::Deny,
        Some(other) => {
            return Err(ApiError::invalid(format!(
                "mode must be \"auto\", \"ask\" or \"deny\", got {other:?}"
            )));
        }
        None => return Err(ApiError::bad("mode is missing")),
    };
    let timeout_s = number(&body, "timeout_s")?;
    app.hub.apply(|s| s.set_policy(mode, timeout_s))?;
    ok(json!({"policy": crate::state::policy_json(app.hub.station().policy())}))
}

async fn map_save(
    State(app): State<AppState>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult {
    app.check_write(&headers)?;
    body_object(&headers, body, &[])?;
    let hub = app.hub.clone();
    let saved = tokio::task::spawn_blocking(move || hub.save_map())
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?
        .map_err(|e| {
            tracing::error!("saving the map: {e:#}");
            ApiError::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                format!("saving the map failed: {e:#}"),
            )
        })?;
    ok(json!({
        "seq": saved.seq,
        "files": {"npz": saved.npz, "yaml": saved.yaml, "pgm": saved.pgm},
        "npz_bytes": saved.npz_bytes,
        "took_ms": saved.took_ms,
    }))
}
