//! Keyboard play in the browser: the project's web stack (axum, as dream play and the feedback
//! broker; the `service` feature) serves on loopback one page, while a thread steps the env at
//! 50 Hz with the [`Keyboard`] action. The page holds one WebSocket (`/ws`): every new frame is
//! pushed to it as a PNG (binary message) after its `/status` line (text message), and the page
//! sends its arrow keys back on it (`ArrowLeft 1` / `ArrowLeft 0`). For tools and tests the same
//! server answers `/frame.png`, `/status` and `/key?k=ArrowLeft&d=1`. Episodes restart when they
//! end. No Zenoh here.

use crate::config::SimConfig;
use crate::env::CarEnv;
use crate::keyboard::{Key, Keyboard};
use crate::record::end_reason_str;
use dropj_env::Env;
use dropj_protocol::msg::CarAction;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The page: shows the frames the WebSocket pushes and sends the arrow keys on it.
pub const PAGE: &str = r#"<!doctype html><html><head><meta charset="utf-8"><title>dropj play</title>
<style>body{background:#222;color:#ddd;font-family:sans-serif;text-align:center}img{image-rendering:pixelated;width:512px;height:512px}</style></head>
<body><h3>dropj — arrow keys drive (steer −1/0/+1, gas 1, brake 0.8)</h3><img id="v"><pre id="s"></pre>
<script>
const v=document.getElementById('v'), s=document.getElementById('s');
const ws=new WebSocket('ws://'+location.host+'/ws'); ws.binaryType='blob';
ws.onmessage=e=>{ if(typeof e.data==='string'){ s.textContent=e.data; return; }
  const old=v.src; v.src=URL.createObjectURL(e.data); if(old.startsWith('blob:')) URL.revokeObjectURL(old); };
ws.onclose=()=>{ s.textContent='disconnected (reload the page)'; };
const held={};
function send(k,d){ if(ws.readyState===1) ws.send(k+' '+(d?1:0)); }
addEventListener('keydown',e=>{ if(e.key.startsWith('Arrow')){ e.preventDefault(); if(!held[e.key]){held[e.key]=1; send(e.key,1);} }});
addEventListener('keyup',e=>{ if(e.key.startsWith('Arrow')){ e.preventDefault(); held[e.key]=0; send(e.key,0);} });
</script></body></html>"#;

/// Shared state of the play server.
#[derive(Default)]
pub struct PlayState {
    /// The keyboard action.
    pub keyboard: Keyboard,
    /// The latest PNG of the large view.
    pub png: Vec<u8>,
    /// `/status`: `step N return R tiles T episodes E speed_mps V steer S gas G brake B ignored I`
    /// (space-separated name value pairs, for people and for tests).
    pub status: String,
    /// Page messages that were not key messages (ignored and counted).
    pub ignored: u64,
    /// Frames stepped so far (the number of the latest `png`).
    pub seq: u64,
    /// Called by the env thread after each new frame with its `seq` (the server's push).
    pub on_frame: Option<Box<dyn Fn(u64) + Send>>,
}

/// An action as people read it (and as `name value` pairs): `steer -1.00 gas 1.00 brake 0.00`.
pub fn action_text(a: &CarAction) -> String {
    format!("steer {:.2} gas {:.2} brake {:.2}", a.steer, a.gas, a.brake)
}

/// Runs the env loop in a thread; returns the shared state and a stop flag.
pub fn start_sim(
    cfg: SimConfig,
    seed: u64,
    view_px: u32,
) -> (Arc<Mutex<PlayState>>, Arc<AtomicBool>) {
    let state = Arc::new(Mutex::new(PlayState::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let (st, sp) = (state.clone(), stop.clone());
    std::thread::spawn(move || {
        let mut env = CarEnv::new(cfg);
        let mut episodes = 0u32;
        if let Err(e) = env.reset(Some(seed)) {
            tracing::error!("reset failed: {e}");
            return;
        }
        let period = Duration::from_millis(20);
        let mut next = Instant::now();
        while !sp.load(Ordering::Relaxed) {
            let action = st.lock().map(|s| s.keyboard.action).unwrap_or_default();
            match env.step(&action) {
                Ok(step) if step.done() => {
                    episodes += 1;
                    let m = env.metrics();
                    tracing::info!(
                        return_ = m.episode_return,
                        grass_rate = m.grass_rate(),
                        "episode {episodes} ended: {}",
                        end_reason_str(step.end).replace('_', " ")
                    );
                    if let Err(e) = env.reset(None) {
                        tracing::error!("reset failed: {e}");
                        return;
                    }
                }
                Ok(_) => {}
                Err(e) => tracing::warn!("step refused: {e}"),
            }
            let png = env
                .render_view(view_px)
                .and_then(|f| f.to_png().ok())
                .unwrap_or_default();
            let m = env.metrics();
            let speed_mps = env.car_states().first().map(|h| h.speed()).unwrap_or(0.0);
            if let Ok(mut s) = st.lock() {
                s.png = png;
                s.status = format!(
                    "step {} return {} tiles {} episodes {episodes} speed_mps {speed_mps:.3} {} ignored {}",
                    m.steps,
                    m.episode_return,
                    m.tiles_visited,
                    action_text(&action),
                    s.ignored
                );
                s.seq += 1;
                if let Some(f) = &s.on_frame {
                    f(s.seq);
                }
            }
            next += period;
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            } else {
                next = now;
            }
        }
    });
    (state, stop)
}

/// The reply to `/key?k=<browser key>&d=<1|0>`: the action after it, or `None` for a key that
/// is not an arrow.
pub fn key_event(state: &Mutex<PlayState>, query: &str) -> Option<String> {
    let mut key = None;
    let mut down = false;
    for kv in query.split('&') {
        match kv.split_once('=') {
            Some(("k", v)) => key = Key::from_browser(v),
            Some(("d", v)) => down = v == "1",
            _ => {}
        }
    }
    apply_key(state, key?, down)
}

/// A key message of the page's WebSocket, `<browser key> <1|0>` (`ArrowLeft 1`): the action
/// after it, or `None` for a message that is not one (counted in `ignored` by the server).
pub fn ws_key(state: &Mutex<PlayState>, text: &str) -> Option<String> {
    let (k, d) = text.trim().split_once(' ')?;
    let down = match d {
        "1" => true,
        "0" => false,
        _ => return None,
    };
    apply_key(state, Key::from_browser(k)?, down)
}

/// Presses or releases `key`; the action after it as text.
fn apply_key(state: &Mutex<PlayState>, key: Key, down: bool) -> Option<String> {
    Some(match state.lock() {
        Ok(mut s) => {
            if down {
                s.keyboard.press(key);
            } else {
                s.keyboard.release(key);
            }
            action_text(&s.keyboard.action)
        }
        Err(_) => String::new(),
    })
}

/// Serves the page on `listener` until the process ends (TCP_NODELAY on every connection, as
/// the other pages).
#[cfg(feature = "service")]
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: Arc<Mutex<PlayState>>,
) -> std::io::Result<()> {
    use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
    use axum::extract::{RawQuery, State};
    use axum::http::{StatusCode, header};
    use axum::response::{Html, IntoResponse};
    use axum::routing::get;

    type St = State<Arc<Mutex<PlayState>>>;
    const NO_STORE: (header::HeaderName, &str) = (header::CACHE_CONTROL, "no-store");
    async fn frame(State(st): St) -> impl IntoResponse {
        let png = st.lock().map(|s| s.png.clone()).unwrap_or_default();
        ([(header::CONTENT_TYPE, "image/png"), NO_STORE], png)
    }
    async fn status(State(st): St) -> impl IntoResponse {
        let s = st.lock().map(|s| s.status.clone()).unwrap_or_default();
        ([(header::CONTENT_TYPE, "text/plain"), NO_STORE], s)
    }
    async fn key(State(st): St, RawQuery(q): RawQuery) -> impl IntoResponse {
        match key_event(&st, q.as_deref().unwrap_or("")) {
            Some(t) => (StatusCode::OK, [NO_STORE], t),
            None => (
                StatusCode::BAD_REQUEST,
                [NO_STORE],
                "unknown key".to_string(),
            ),
        }
    }
    async fn ws(
        ws: WebSocketUpgrade,
        State(st): St,
        axum::Extension(frames): axum::Extension<tokio::sync::watch::Receiver<u64>>,
    ) -> impl IntoResponse {
        ws.on_upgrade(move |socket| push(socket, st, frames))
    }
    /// One page: the latest frame at once, then every new one as it is stepped (a page that
    /// falls behind skips to the newest), and its key messages.
    async fn push(
        mut socket: WebSocket,
        st: Arc<Mutex<PlayState>>,
        mut frames: tokio::sync::watch::Receiver<u64>,
    ) {
        frames.mark_changed();
        loop {
            tokio::select! {
                changed = frames.changed() => {
                    if changed.is_err() { break; }
                    frames.borrow_and_update();
                    let Ok((status, png)) = st.lock().map(|s| (s.status.clone(), s.png.clone())) else { break };
                    if png.is_empty() { continue; }
                    if socket.send(Message::Text(status.into())).await.is_err()
                        || socket.send(Message::Binary(png.into())).await.is_err()
                    {
                        break;
                    }
                }
                msg = socket.recv() => match msg {
                    Some(Ok(Message::Text(t))) => {
                        if ws_key(&st, t.as_str()).is_none() {
                            if let Ok(mut s) = st.lock() { s.ignored += 1; }
                            tracing::debug!("ignored a page message: {:?}", t.as_str());
                        }
                    }
                    Some(Ok(Message::Binary(_))) => {
                        if let Ok(mut s) = st.lock() { s.ignored += 1; }
                    }
                    Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break,
                    Some(Ok(_)) => {}
                }
            }
        }
    }
    // The env thread tells every page's socket of a new frame through one watch channel.
    let (tx, frames) = tokio::sync::watch::channel(0u64);
    if let Ok(mut s) = state.lock() {
        s.on_frame = Some(Box::new(move |n| {
            tx.send_replace(n);
        }));
    }
    let app = axum::Router::new()
        .route("/", get(|| async { Html(PAGE) }))
        .route("/ws", get(ws))
        .route("/frame.png", get(frame))
        .route("/status", get(status))
        .route("/key", get(key))
        .layer(axum::Extension(frames))
        .with_state(state);
    let listener = axum::serve::ListenerExt::tap_io(listener, |tcp| {
        if let Err(e) = tcp.set_nodelay(true) {
            tracing::debug!("TCP_NODELAY on a page connection: {e}");
        }
    });
    axum::serve(listener, app).await
}

#[cfg(all(test, feature = "service"))]
mod tests {
    use super::*;
    use std::io::{Read, Write};
    use std::net::TcpStream;

    fn get(addr: std::net::SocketAddr, path: &str) -> (String, Vec<u8>) {
        let mut s = TcpStream::connect(addr).expect("connect");
        write!(
            s,
            "GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n"
        )
        .expect("write");
        let mut buf = Vec::new();
        s.read_to_end(&mut buf).expect("read");
        let split = buf
            .windows(4)
            .position(|w| w == b"\r\n\r\n")
            .expect("header end");
        (
            String::from_utf8_lossy(&buf[..split]).to_string(),
            buf[split + 4..].to_vec(),
        )
    }

    #[test]
    fn websocket_key_messages_press_and_release_and_others_are_refused() {
        let state = Mutex::new(PlayState::default());
        assert_eq!(
            ws_key(&state, "ArrowUp 1").as_deref(),
            Some("steer 0.00 gas 1.00 brake 0.00")
        );
        assert_eq!(
            ws_key(&state, "ArrowLeft 1").as_deref(),
            Some("steer -1.00 gas 1.00 brake 0.00")
        );
        assert_eq!(
            ws_key(&state, "ArrowUp 0").as_deref(),
            Some("steer -1.00 gas 0.00 brake 0.00")
        );
        for bad in ["", "ArrowUp", "ArrowUp 2", "Space 1", "{\"k\":1}"] {
            assert_eq!(ws_key(&state, bad), None, "{bad:?}");
        }
    }

    #[test]
    fn page_frames_and_keys_over_http() {
        let (state, stop) = start_sim(SimConfig::default(), 1, 128);
        let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        listener.set_nonblocking(true).expect("nonblocking");
        let addr = listener.local_addr().expect("addr");
        let st = state.clone();
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("runtime");
            rt.block_on(async move {
                let l = tokio::net::TcpListener::from_std(listener).expect("tokio listener");
                serve(l, st).await
            })
        });
        let (h, body) = get(addr, "/");
        assert!(h.starts_with("HTTP/1.1 200"));
        assert!(
            String::from_utf8_lossy(&body).contains("ArrowLeft")
                || String::from_utf8_lossy(&body).contains("Arrow")
        );
        let (_, body) = get(addr, "/key?k=ArrowUp&d=1");
        assert_eq!(
            String::from_utf8_lossy(&body),
            "steer 0.00 gas 1.00 brake 0.00"
        );
        let (_, body) = get(addr, "/key?k=ArrowLeft&d=1");
        assert_eq!(
            String::from_utf8_lossy(&body),
            "steer -1.00 gas 1.00 brake 0.00"
        );
        // The sim thread publishes a frame and a status line within a few 20-ms ticks.
        let deadline = Instant::now() + Duration::from_secs(10);
        let png = loop {
            let (h, png) = get(addr, "/frame.png");
            assert!(h.contains("image/png"));
            if png.len() > 8 {
                break png;
            }
            assert!(Instant::now() < deadline, "no frame within 10 s");
            std::thread::sleep(Duration::from_millis(20));
        };
        assert_eq!(&png[1..4], b"PNG");
        let (_, status) = get(addr, "/status");
        let status = String::from_utf8_lossy(&status);
        assert!(
            status.starts_with("step ") && !status.contains('{') && !status.contains(':'),
            "status is not name value pairs: {status}"
        );
        let (h, _) = get(addr, "/key?k=Space&d=1");
        assert!(h.starts_with("HTTP/1.1 400"));
        stop.store(true, Ordering::Relaxed);
    }
}
