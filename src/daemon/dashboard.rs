//! The dashboard's server (issue 27): axum on the daemon's tokio runtime.
//! The scheduler publishes a [`Snapshot`] at most every
//! [`PUBLISH_PERIOD_S`] with a page open (every [`IDLE_PUBLISH_PERIOD_S`]
//! without) on a `watch` channel; one task turns each into JSON once, and
//! every page's event stream sends each as it comes (a slow page skips to
//! the latest). No HTTP
//! work runs in the tick. Writes (driver controls, injections, `ClearDTC`)
//! need the token printed at start-up and this dashboard's own Origin;
//! injections and `ClearDTC` go through the control channel that
//! `tcu-emu inject` uses. The driver controls start, on first use, a
//! driver tool of the daemon's own on a bus connection of its own, so that
//! its `DRV_*` frames reach the TCU by the bus, E2E and all.

use std::convert::Infallible;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use tokio::sync::watch;
use tracing::{info, warn};

use super::os::{ControlRequest, lock};
use crate::can::Peer;
use crate::dashboard::security::{TOKEN_HEADER, check_write};
use crate::dashboard::{
    IDLE_PUBLISH_PERIOD_S, PUBLISH_PERIOD_S, ShiftTrace, Signal, Snapshot, assets,
};
use crate::peers::driver::DriverPeer;
use crate::peers::live::{DriveRequest, LiveControls};

/// What the scheduler publishes.
#[derive(Default)]
pub(super) struct Published {
    snapshot: Snapshot,
    last_shift: Option<Arc<ShiftTrace>>,
}

/// The scheduler's end: publishes when due.
pub(super) struct DashLink {
    tx: watch::Sender<Arc<Published>>,
    viewers: Arc<AtomicUsize>,
    next_s: f64,
}

impl DashLink {
    /// At the wake-up `now_s`: a snapshot, when one is due.
    pub(super) fn publish<P: Peer>(&mut self, peer: &P, now_s: f64) {
        if now_s < self.next_s {
            return;
        }
        let period = if self.viewers.load(Ordering::Relaxed) > 0 {
            PUBLISH_PERIOD_S
        } else {
            IDLE_PUBLISH_PERIOD_S
        };
        self.next_s = now_s + period;
        if let Some(snapshot) = peer.dashboard_snapshot() {
            let last_shift = peer.dashboard_last_shift();
            self.tx.send_replace(Arc::new(Published {
                snapshot,
                last_shift,
            }));
        }
    }
}

/// Where the dashboard listens, and who may reach it.
#[derive(Clone, Debug)]
pub struct DashboardPlan {
    pub listen: SocketAddr,
    /// The driver tool the controls start (`None`: no controls).
    pub driver: Option<(crate::bus::BusAddr, Arc<Mutex<LiveControls>>)>,
}

/// The driver the controls start on first use.
pub(super) type DriverSlot = Option<DriverPeer>;

struct App {
    token: String,
    registry_json: String,
    json: watch::Receiver<Arc<str>>,
    published: watch::Receiver<Arc<Published>>,
    viewers: Arc<AtomicUsize>,
    control: Mutex<Option<std::sync::mpsc::Sender<ControlRequest>>>,
    controls: Option<Arc<Mutex<LiveControls>>>,
    driver: Mutex<DriverSlot>,
    driving: AtomicBool,
    /// Set by `POST /api/drive/release`: the page's driver stops sending.
    release: AtomicBool,
    /// The page driver's time 0 (kept over a release and a new start).
    origin: tokio::time::Instant,
    bus: Option<crate::bus::BusAddr>,
    stop: watch::Receiver<bool>,
}

/// Binds `plan.listen` and serves; `None` when it cannot bind (logged: the
/// TCU runs on without it).
pub(super) fn start(
    rt: &tokio::runtime::Runtime,
    plan: DashboardPlan,
    (signals, driver): (Arc<Vec<Signal>>, DriverSlot),
    control: Option<std::sync::mpsc::Sender<ControlRequest>>,
    (token, stop): (String, &watch::Receiver<bool>),
) -> Option<(DashLink, tokio::task::JoinHandle<()>)> {
    let _guard = rt.enter();
    let listener = match std::net::TcpListener::bind(plan.listen)
        .and_then(|l| l.set_nonblocking(true).map(|()| l))
        .and_then(tokio::net::TcpListener::from_std)
    {
        Ok(l) => l,
        Err(e) => {
            warn!(
                "the dashboard is off: cannot listen on {}: {e}",
                plan.listen
            );
            return None;
        }
    };
    let addr = listener.local_addr().unwrap_or(plan.listen);
    info!(
        "dashboard on http://{addr}/ (writes need the token {token}: open http://{addr}/?token={token})"
    );
    let (tx, published) = watch::channel(Arc::new(Published::default()));
    let (json_tx, json) = watch::channel(Arc::<str>::from("{}"));
    let viewers = Arc::new(AtomicUsize::new(0));
    let (bus, controls) = plan
        .driver
        .map_or((None, None), |(b, c)| (Some(b), Some(c)));
    let app = Arc::new(App {
        token,
        registry_json: serde_json::to_string(&*signals).unwrap_or_else(|_| "[]".into()),
        json,
        published: published.clone(),
        viewers: Arc::clone(&viewers),
        control: Mutex::new(control),
        controls,
        driver: Mutex::new(driver),
        driving: AtomicBool::new(false),
        release: AtomicBool::new(false),
        origin: tokio::time::Instant::now(),
        bus,
        stop: stop.clone(),
    });
    rt.spawn(serialize(published, json_tx, stop.clone()));
    let router = axum::Router::new()
        .route("/", get(index))
        .route(
            "/app.js",
            get(|| async { asset("text/javascript", assets::APP_JS) }),
        )
        .route(
            "/style.css",
            get(|| async { asset("text/css", assets::STYLE_CSS) }),
        )
        .route("/api/registry", get(registry))
        .route("/api/snapshot", get(snapshot))
        .route("/api/last-shift", get(last_shift))
        .route("/api/stream", get(stream))
        .route("/api/inject", post(inject))
        .route("/api/clear-dtc", post(clear_dtc))
        .route("/api/drive", post(drive))
        .route("/api/drive/release", post(release))
        .with_state(app);
    let mut stop = stop.clone();
    let task = rt.spawn(async move {
        let served = axum::serve(listener, router).with_graceful_shutdown(async move {
            let _ = stop.wait_for(|s| *s).await;
        });
        if let Err(e) = served.await {
            warn!("the dashboard stopped: {e}");
        }
    });
    Some((
        DashLink {
            tx,
            viewers,
            next_s: 0.0,
        },
        task,
    ))
}

/// Each published snapshot as JSON, once, whatever the number of pages.
async fn serialize(
    mut published: watch::Receiver<Arc<Published>>,
    json: watch::Sender<Arc<str>>,
    mut stop: watch::Receiver<bool>,
) {
    loop {
        tokio::select! {
            changed = published.changed() => if changed.is_err() { return },
            _ = stop.wait_for(|s| *s) => return,
        }
        let p = Arc::clone(&published.borrow_and_update());
        match serde_json::to_string(&p.snapshot) {
            Ok(text) => {
                json.send_replace(Arc::from(text));
            }
            Err(e) => warn!("dashboard: a snapshot did not serialize: {e}"),
        }
    }
}

/// Every response: no caching, and a policy that lets the page reach
/// nothing but this server.
fn with_policy(mut r: Response) -> Response {
    let h = r.headers_mut();
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        header::HeaderValue::from_static(
            "default-src 'self'; img-src 'self' data:; connect-src 'self'; frame-ancestors 'none'",
        ),
    );
    h.insert(
        header::CACHE_CONTROL,
        header::HeaderValue::from_static("no-store"),
    );
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        header::HeaderValue::from_static("nosniff"),
    );
    r
}

fn asset(kind: &'static str, body: &'static str) -> Response {
    with_policy(([(header::CONTENT_TYPE, kind)], body).into_response())
}

fn json_response(body: String) -> Response {
    with_policy(([(header::CONTENT_TYPE, "application/json")], body).into_response())
}

/// A plain-text answer with `status`.
fn reply(status: StatusCode, text: impl Into<String>) -> Response {
    with_policy((status, text.into()).into_response())
}

async fn index() -> Response {
    asset("text/html; charset=utf-8", assets::INDEX_HTML)
}

async fn registry(State(app): State<Arc<App>>) -> Response {
    json_response(app.registry_json.clone())
}

async fn snapshot(State(app): State<Arc<App>>) -> Response {
    let text = Arc::clone(&app.json.borrow());
    json_response(text.to_string())
}

async fn last_shift(State(app): State<Arc<App>>) -> Response {
    let shift = app.published.borrow().last_shift.clone();
    match shift {
        Some(s) => json_response(serde_json::to_string(&*s).unwrap_or_else(|_| "null".into())),
        None => json_response("null".into()),
    }
}

/// Counts a page's stream while it is open.
struct Viewer(Arc<AtomicUsize>);

impl Drop for Viewer {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

async fn stream(State(app): State<Arc<App>>) -> impl IntoResponse {
    app.viewers.fetch_add(1, Ordering::Relaxed);
    let viewer = Viewer(Arc::clone(&app.viewers));
    // Each new snapshot as soon as it is published (at most
    // 1 / PUBLISH_PERIOD_S per second), the latest first.
    let mut json = app.json.clone();
    json.mark_changed();
    let state = (app, json, viewer);
    let events = futures_util::stream::unfold(state, |(app, mut json, viewer)| async move {
        let mut stop = app.stop.clone();
        tokio::select! {
            changed = json.changed() => changed.ok()?,
            _ = stop.wait_for(|s| *s) => return None,
        }
        let now = Arc::clone(&json.borrow_and_update());
        let driving = app.driving.load(Ordering::Relaxed);
        let data = format!("{{\"driving\":{driving},\"snapshot\":{now}}}");
        let event = Ok::<_, Infallible>(Event::default().data(data));
        Some((event, (app, json, viewer)))
    });
    with_policy(
        Sse::new(events)
            .keep_alive(KeepAlive::default())
            .into_response(),
    )
}

/// The body's fields (a form) or its text, and the token from the header
/// or the form.
fn read_write(headers: &HeaderMap, body: &[u8]) -> (Option<String>, Vec<(String, String)>, String) {
    let form = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|t| t.starts_with("application/x-www-form-urlencoded"));
    let fields: Vec<(String, String)> = if form {
        serde_urlencoded::from_bytes(body).unwrap_or_default()
    } else {
        Vec::new()
    };
    let token = headers
        .get(TOKEN_HEADER)
        .and_then(|v| v.to_str().ok())
        .map(str::to_string)
        .or_else(|| {
            fields
                .iter()
                .find(|(k, _)| k == "token")
                .map(|(_, v)| v.clone())
        });
    (token, fields, String::from_utf8_lossy(body).into_owned())
}

/// The token and the Origin, or the refusal (403).
fn authorize(app: &App, headers: &HeaderMap, token: Option<&str>) -> Result<(), Response> {
    let text = |h| {
        headers
            .get(h)
            .and_then(|v: &header::HeaderValue| v.to_str().ok())
    };
    check_write(&app.token, token, text(header::ORIGIN), text(header::HOST)).map_err(|e| {
        warn!("dashboard: write refused: {e}");
        reply(StatusCode::FORBIDDEN, format!("refused: {e}\n"))
    })
}

/// A write's body (its form fields, its text) once its token and Origin
/// passed, or the refusal.
fn authorized(
    app: &App,
    headers: &HeaderMap,
    body: &[u8],
) -> Result<(Vec<(String, String)>, String), Response> {
    let (token, fields, text) = read_write(headers, body);
    authorize(app, headers, token.as_deref()).map(|()| (fields, text))
}

/// A command line through the control channel (as `tcu-emu inject`).
async fn command(app: &App, line: &str) -> Response {
    let sender = lock(&app.control).clone();
    let Some(sender) = sender else {
        return reply(StatusCode::SERVICE_UNAVAILABLE, "no control channel\n");
    };
    let (reply_tx, reply_rx) = tokio::sync::oneshot::channel();
    if sender.send((line.to_string(), reply_tx)).is_err() {
        return reply(StatusCode::SERVICE_UNAVAILABLE, "stopping\n");
    }
    match tokio::time::timeout(Duration::from_secs(2), reply_rx).await {
        Ok(Ok(answer)) => {
            info!("dashboard: {line}: {answer}");
            let status = if answer.starts_with("error") {
                StatusCode::BAD_REQUEST
            } else {
                StatusCode::OK
            };
            reply(status, answer + "\n")
        }
        _ => reply(
            StatusCode::GATEWAY_TIMEOUT,
            "the scheduler did not answer within 2 s\n",
        ),
    }
}

async fn inject(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    body: axum::body::Bytes,
) -> Response {
    let (fields, text) = match authorized(&app, &headers, &body) {
        Ok(w) => w,
        Err(r) => return r,
    };
    let line = fields
        .iter()
        .find(|(k, _)| k == "command")
        .map_or(text, |(_, v)| v.clone());
    command(&app, line.trim()).await
}

async fn clear_dtc(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    body: axum::body::Bytes,
) -> Response {
    if let Err(r) = authorized(&app, &headers, &body) {
        return r;
    }
    command(&app, "clear-dtc").await
}

async fn drive(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    body: axum::body::Bytes,
) -> Response {
    let text = match authorized(&app, &headers, &body) {
        Ok((_, text)) => text,
        Err(r) => return r,
    };
    let (Some(controls), Some(bus)) = (&app.controls, &app.bus) else {
        return reply(
            StatusCode::SERVICE_UNAVAILABLE,
            "no driver controls on this contract\n",
        );
    };
    let req: DriveRequest = match serde_json::from_str(&text) {
        Ok(r) => r,
        Err(e) => {
            return reply(
                StatusCode::BAD_REQUEST,
                format!("not a drive request: {e}\n"),
            );
        }
    };
    // No driver tool to start and none running: the contract has no
    // driver messages (logged at start-up), so nothing would be sent.
    if lock(&app.driver).is_none() && !app.driving.load(Ordering::Relaxed) {
        return reply(
            StatusCode::SERVICE_UNAVAILABLE,
            "no driver controls on this contract\n",
        );
    }
    let applied = lock(controls).apply(&req);
    if let Err(e) = applied {
        return reply(StatusCode::BAD_REQUEST, format!("{e}\n"));
    }
    let peer = lock(&app.driver).take();
    if let Some(peer) = peer {
        match crate::bus::open(bus, &peer.rx_ids(), None) {
            Ok(ends) => {
                warn!(
                    "dashboard: driving from the page now (DRV_* frames on {bus}); another driver tool on the bus would conflict with it"
                );
                app.release.store(false, Ordering::Relaxed);
                app.driving.store(true, Ordering::Relaxed);
                tokio::spawn(drive_loop(peer, ends, Arc::clone(&app)));
            }
            Err(e) => {
                *lock(&app.driver) = Some(peer);
                return reply(
                    StatusCode::SERVICE_UNAVAILABLE,
                    format!("cannot open {bus} for the driver: {e}\n"),
                );
            }
        }
    }
    let c = lock(controls).clone();
    with_policy(
        format!(
            "ok: selector {} pedal {:.0} % brake {:.0} %\n",
            c.selector.letter(),
            c.pedal_pct,
            c.brake_pct
        )
        .into_response(),
    )
}

/// `POST /api/drive/release`: the page's driver stops sending (the bus is
/// left to another driver tool); the next control starts it again.
async fn release(
    State(app): State<Arc<App>>,
    headers: HeaderMap,
    body: axum::body::Bytes,
) -> Response {
    if let Err(r) = authorized(&app, &headers, &body) {
        return r;
    }
    if !app.driving.load(Ordering::Relaxed) {
        return reply(StatusCode::OK, "ok: the page was not driving\n");
    }
    app.release.store(true, Ordering::Relaxed);
    reply(StatusCode::OK, "ok: released\n")
}

/// The page's driver tool: its frames at their cycles until the stop or a
/// release (which puts it back for the next start).
async fn drive_loop(
    mut peer: DriverPeer,
    (mut tx, mut rx): (
        Box<dyn crate::bus::FrameSink>,
        Box<dyn crate::bus::FrameSource>,
    ),
    app: Arc<App>,
) {
    let period = peer.tick_period_s().unwrap_or(0.01);
    let mut interval = tokio::time::interval(Duration::from_secs_f64(period));
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut stop = app.stop.clone();
    let (mut frames, mut notes) = (Vec::new(), Vec::new());
    loop {
        tokio::select! {
            _ = interval.tick() => {}
            _ = stop.wait_for(|s| *s) => return,
        }
        if app.release.swap(false, Ordering::Relaxed) {
            info!(
                "dashboard: the page's driver released: no DRV_* frames from it until the next control"
            );
            // The peer back first: a control meanwhile finds it to start.
            *lock(&app.driver) = Some(peer);
            app.driving.store(false, Ordering::Relaxed);
            return;
        }
        let now_s = app.origin.elapsed().as_secs_f64();
        while let Ok(Some(f)) = rx.recv() {
            let _ = peer.on_frame(now_s, &f);
        }
        frames.clear();
        notes.clear();
        peer.tick(now_s, &mut frames, &mut notes);
        for f in &frames {
            if let Err(e) = tx.send(f) {
                warn!("dashboard driver: send {} failed: {e}", f.id);
            }
        }
    }
}
