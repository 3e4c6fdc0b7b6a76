//! Browser play: a page on loopback (axum, one WebSocket per page) showing the decoded dream
//! frame upscaled nearest-neighbour (a canvas of the model's size drawn with
//! `image-rendering: pixelated`), the reference arrow keys, pause (P or Space), restart (R),
//! the episode counter and the time left. The dream steps at a fixed rate on its own thread
//! ([`game_loop`]), whether or not frames reach the page; every step is written to D before its
//! frame is pushed. Frames are pushed, never polled: a `watch` channel holds the newest, so a
//! slow page skips frames (viewers may drop) while D loses nothing.
//!
//! Bad input is counted and ignored: a message that is not the page's JSON, an unknown key,
//! key events beyond a queue of [`KEY_QUEUE`] (a flood), a page that goes away mid-episode
//! (the dream pauses until a page is back and the player resumes it). The session starts
//! stepping when the first page connects.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::Router;
use axum::extract::State;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::{Html, IntoResponse};
use axum::routing::get;
use serde::{Deserialize, Serialize};
use tokio::sync::watch;

use crate::PlayError;
use crate::keys::{Key, Keyboard};
use crate::record::next_episode;
use crate::session::{Live, Run};

/// Key and control events queued from the pages to the dream; more are dropped and counted.
pub const KEY_QUEUE: usize = 256;

/// The highest step rate a session accepts.
pub const MAX_RATE_HZ: f64 = 50.0;

/// What the page sends.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "t", rename_all = "snake_case")]
enum PageMsg {
    Key { k: String, d: u8 },
    Pause,
    Restart,
}

/// An event for the dream thread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// A key went down (`true`) or up.
    Key(Key, bool),
    /// Toggle pause.
    Pause,
    /// End the episode (aborted) and start the next.
    Restart,
    /// A page connected.
    Connected,
    /// A page went away.
    Disconnected,
}

/// Counters of bad input and connections, shared by the pages and the dream.
#[derive(Debug, Default)]
pub struct Counters {
    /// Messages that did not parse.
    pub bad_messages: AtomicU64,
    /// Key names that are not arrows.
    pub unknown_keys: AtomicU64,
    /// Events dropped because the queue was full.
    pub flooded: AtomicU64,
    /// Pages that connected.
    pub connects: AtomicU64,
    /// Pages that went away.
    pub disconnects: AtomicU64,
}

/// What the page shows besides the frame (sent as JSON before each frame).
#[derive(Debug, Clone, Default, Serialize)]
pub struct Status {
    /// Episode number (of D).
    pub episode: u64,
    /// Episodes D will hold.
    pub episodes: u64,
    /// Steps of this episode so far.
    pub step: u32,
    /// Steps per episode.
    pub steps: u32,
    /// Seconds left in the episode at the step rate.
    pub time_left_s: f64,
    /// Paused (by the player, or no page).
    pub paused: bool,
    /// Every episode is done.
    pub finished: bool,
    /// The action of the last step.
    pub steer: f32,
    /// Gas of the last step.
    pub gas: f32,
    /// Brake of the last step.
    pub brake: f32,
    /// Frame side, pixels.
    pub size: u32,
    /// Frames pushed since start.
    pub seq: u64,
    /// Bad messages, unknown keys, flooded events so far.
    pub ignored: u64,
}

/// The newest frame and its status.
#[derive(Debug, Clone, Default)]
pub struct Shown {
    /// Status.
    pub status: Status,
    /// rgb8 frame.
    pub frame: Arc<Vec<u8>>,
}

#[derive(Clone)]
struct AppState {
    events: SyncSender<Event>,
    shown: watch::Receiver<Shown>,
    counters: Arc<Counters>,
}

/// The page (one file; no assets).
pub const PAGE: &str = r#"<!doctype html><html><head><meta charset="utf-8"><title>dropj dream play</title>
<style>body{font-family:sans-serif;background:#222;color:#eee}canvas{width:504px;height:504px;image-rendering:pixelated;background:#000}</style></head>
<body><h3>dropj — drive in the dream: arrows (steer −1/0/+1, gas 1, brake 0.8), P or Space pause, R restart</h3>
<canvas id="c" width="84" height="84"></canvas><pre id="s">connecting…</pre>
<script>
const c=document.getElementById('c'),x=c.getContext('2d'),s=document.getElementById('s');
window.dream={frames:0,status:null,sum:0,keyAt:{},latencies:[]};
let held={},st=null,ws=new WebSocket('ws://'+location.host+'/ws');ws.binaryType='arraybuffer';
ws.onmessage=e=>{ if(typeof e.data==='string'){st=JSON.parse(e.data);window.dream.status=st;
  s.textContent='episode '+(st.episode+1)+' of '+st.episodes+'   step '+st.step+' / '+st.steps+'   time left '+st.time_left_s.toFixed(1)+' s'+(st.paused?'   PAUSED':'')+(st.finished?'   FINISHED':'')+'\nsteer '+st.steer.toFixed(2)+' gas '+st.gas.toFixed(2)+' brake '+st.brake.toFixed(2);return;}
  const d=new Uint8Array(e.data),n=st?st.size:84; if(c.width!==n){c.width=n;c.height=n;}
  const im=x.createImageData(n,n); let sum=0;
  for(let i=0,j=0;i<n*n;i++,j+=3){im.data[4*i]=d[j];im.data[4*i+1]=d[j+1];im.data[4*i+2]=d[j+2];im.data[4*i+3]=255;sum+=d[j]+3*d[j+1]+7*d[j+2];}
  x.putImageData(im,0,0); const w=window.dream; w.frames++; w.sum=sum;
  const now=performance.now(); for(const k in w.keyAt){ if(st&&st.step>w.keyAt[k].step){w.latencies.push(now-w.keyAt[k].t);delete w.keyAt[k];}} };
ws.onclose=()=>{s.textContent='disconnected';};
function send(o){ if(ws.readyState===1) ws.send(JSON.stringify(o)); }
addEventListener('keydown',e=>{ if(e.key.startsWith('Arrow')){e.preventDefault(); if(!held[e.key]){held[e.key]=1; window.dream.keyAt[e.key]={t:performance.now(),step:st?st.step:0}; send({t:'key',k:e.key,d:1});}}
  else if(e.key==='p'||e.key===' '){e.preventDefault(); if(!e.repeat) send({t:'pause'});} else if(e.key==='r'){ if(!e.repeat) send({t:'restart'});} });
addEventListener('keyup',e=>{ if(e.key.startsWith('Arrow')){e.preventDefault(); held[e.key]=0; send({t:'key',k:e.key,d:0});} });
</script></body></html>"#;

async fn page() -> Html<&'static str> {
    Html(PAGE)
}

async fn ws_upgrade(ws: WebSocketUpgrade, State(st): State<AppState>) -> impl IntoResponse {
    ws.on_upgrade(move |socket| handle(socket, st))
}

fn queue(st: &AppState, ev: Event) {
    match st.events.try_send(ev) {
        Ok(()) => {}
        Err(TrySendError::Full(_)) => {
            st.counters.flooded.fetch_add(1, Ordering::Relaxed);
        }
        Err(TrySendError::Disconnected(_)) => {}
    }
}

/// What one page's text message asks for, or why it is ignored.
fn parse(text: &str, counters: &Counters) -> Option<Event> {
    match serde_json::from_str::<PageMsg>(text) {
        Ok(PageMsg::Key { k, d }) => match Key::from_browser(&k) {
            Some(key) => Some(Event::Key(key, d != 0)),
            None => {
                counters.unknown_keys.fetch_add(1, Ordering::Relaxed);
                None
            }
        },
        Ok(PageMsg::Pause) => Some(Event::Pause),
        Ok(PageMsg::Restart) => Some(Event::Restart),
        Err(_) => {
            counters.bad_messages.fetch_add(1, Ordering::Relaxed);
            None
        }
    }
}

async fn send_shown(socket: &mut WebSocket, shown: &Shown) -> bool {
    let Ok(text) = serde_json::to_string(&shown.status) else {
        return false;
    };
    if socket.send(Message::Text(text.into())).await.is_err() {
        return false;
    }
    let bytes = axum::body::Bytes::copy_from_slice(&shown.frame);
    socket.send(Message::Binary(bytes)).await.is_ok()
}

async fn handle(mut socket: WebSocket, st: AppState) {
    st.counters.connects.fetch_add(1, Ordering::Relaxed);
    // Connection events are never dropped: they decide whether the dream runs.
    let _ = st.events.send(Event::Connected);
    let mut shown = st.shown.clone();
    let first = shown.borrow_and_update().clone();
    let mut alive = send_shown(&mut socket, &first).await;
    while alive {
        tokio::select! {
            changed = shown.changed() => {
                if changed.is_err() { break; }
                let s = shown.borrow_and_update().clone();
                alive = send_shown(&mut socket, &s).await;
            }
            msg = socket.recv() => match msg {
                Some(Ok(Message::Text(t))) => {
                    if let Some(ev) = parse(t.as_str(), &st.counters) { queue(&st, ev); }
                }
                Some(Ok(Message::Binary(_))) => {
                    st.counters.bad_messages.fetch_add(1, Ordering::Relaxed);
                }
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break,
                Some(Ok(_)) => {}
            }
        }
    }
    st.counters.disconnects.fetch_add(1, Ordering::Relaxed);
    let _ = st.events.send(Event::Disconnected);
}

/// The web side of a session: the router and the channels to the dream thread.
pub struct Web {
    /// The router (serve it with `axum::serve`).
    pub router: Router,
    /// Events for [`game_loop`].
    pub events: Receiver<Event>,
    /// Where [`game_loop`] pushes frames.
    pub shown: watch::Sender<Shown>,
    /// Bad-input counters.
    pub counters: Arc<Counters>,
}

/// The page's router and its channels.
pub fn web() -> Web {
    let (tx, rx) = std::sync::mpsc::sync_channel(KEY_QUEUE);
    let (shown_tx, shown_rx) = watch::channel(Shown::default());
    let counters = Arc::new(Counters::default());
    let state = AppState {
        events: tx,
        shown: shown_rx,
        counters: counters.clone(),
    };
    let router = Router::new()
        .route("/", get(page))
        .route("/ws", get(ws_upgrade))
        .with_state(state);
    Web {
        router,
        events: rx,
        shown: shown_tx,
        counters,
    }
}

/// Binds the page on `addr` (loopback only) and serves it until `stop` is set.
pub async fn serve(
    router: Router,
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    bound: impl FnOnce(SocketAddr),
) -> Result<(), PlayError> {
    if !addr.ip().is_loopback() {
        return Err(PlayError::Web(format!(
            "{addr} is not a loopback address: the page serves this machine only"
        )));
    }
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|e| PlayError::Web(format!("binding {addr}: {e}")))?;
    let local = listener
        .local_addr()
        .map_err(|e| PlayError::Web(e.to_string()))?;
    bound(local);
    // TCP_NODELAY: a frame follows its status message at once; with Nagle's algorithm the
    // second write waited for the page's delayed ACK (about 40 ms on loopback).
    let listener = axum::serve::ListenerExt::tap_io(listener, |tcp| {
        if let Err(e) = tcp.set_nodelay(true) {
            tracing::debug!("TCP_NODELAY on a page connection: {e}");
        }
    });
    axum::serve(listener, router)
        .with_graceful_shutdown(async move {
            while !stop.load(Ordering::Relaxed) {
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        })
        .await
        .map_err(|e| PlayError::Web(e.to_string()))
}

/// What a browser session did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct PlayReport {
    /// Episodes finished (time limit) or aborted (restart, quit).
    pub episodes: Vec<(u64, u32, String)>,
    /// Steps in all.
    pub steps: u64,
}

fn ignored(c: &Counters) -> u64 {
    c.bad_messages.load(Ordering::Relaxed)
        + c.unknown_keys.load(Ordering::Relaxed)
        + c.flooded.load(Ordering::Relaxed)
}

/// When the step due at `sched` on the fixed-rate clock is taken after a key changed the action
/// at `now`: at once, but not more than half a `period` before `sched`.
fn pull_forward(sched: Instant, period: Duration, now: Instant) -> Instant {
    let earliest = sched.checked_sub(period / 2).unwrap_or(sched);
    now.max(earliest).min(sched)
}

/// The dream thread of a browser session: steps the current episode with the keyboard's
/// action at `rate_hz` while a page is connected and the player has not paused, writes every
/// step, pushes each frame, and moves on to the next episode at the time limit or on restart,
/// until D holds `episodes` or `stop` is set (the open episode is then written as aborted).
pub fn game_loop(
    run: &Run<'_>,
    episodes: u64,
    rate_hz: f64,
    events: &Receiver<Event>,
    shown: &watch::Sender<Shown>,
    counters: &Counters,
    stop: &AtomicBool,
) -> Result<PlayReport, PlayError> {
    if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= MAX_RATE_HZ) {
        return Err(PlayError::Web(format!(
            "step rate {rate_hz} is outside (0, {MAX_RATE_HZ}] steps/s"
        )));
    }
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let steps = run.meta.steps_per_episode;
    let size = run.model.size_px() as u32;
    let mut report = PlayReport::default();
    let mut kb = Keyboard::default();
    let mut pages = 0u32;
    let mut paused = false;
    let mut seq = 0u64;
    let mut n = next_episode(&run.out);
    let mut live: Option<Live> = if n < episodes {
        Some(run.open(n)?)
    } else {
        None
    };
    let mut rng = run.sampler(n);
    // `sched` is when the next step is due on the fixed-rate clock, `next_tick` when it is
    // taken: a key that changes the action pulls the due step forward to at once, but never
    // more than half a period ahead of the clock (so steps stay at least half a period apart
    // and the count never runs ahead of rate x time by more than one step).
    let mut sched = Instant::now();
    let mut next_tick = sched;
    let push = |live: &Option<Live>, n: u64, paused: bool, seq: &mut u64, kb: &Keyboard| {
        *seq += 1;
        let step = live.as_ref().map_or(0, |l| l.writer.steps());
        let status = Status {
            episode: n.min(episodes.saturating_sub(1)),
            episodes,
            step,
            steps,
            time_left_s: f64::from(steps - step.min(steps)) / rate_hz,
            paused,
            finished: live.is_none(),
            steer: kb.action.steer,
            gas: kb.action.gas,
            brake: kb.action.brake,
            size,
            seq: *seq,
            ignored: ignored(counters),
        };
        let frame = live.as_ref().map(|l| Arc::new(l.frame.clone()));
        shown.send_modify(|s| {
            s.status = status;
            if let Some(f) = frame {
                s.frame = f;
            }
        });
    };
    push(&live, n, paused, &mut seq, &kb);
    while !stop.load(Ordering::Relaxed) {
        let running = live.is_some() && pages > 0 && !paused;
        let wait = if running {
            next_tick.saturating_duration_since(Instant::now())
        } else {
            Duration::from_millis(100)
        };
        let mut changed = false;
        let before = kb.action;
        match events.recv_timeout(wait) {
            Ok(ev) => {
                changed = true;
                match ev {
                    Event::Key(k, true) => kb.press(k),
                    Event::Key(k, false) => kb.release(k),
                    Event::Pause => paused = !paused,
                    Event::Connected => pages += 1,
                    Event::Disconnected => {
                        pages = pages.saturating_sub(1);
                        if pages == 0 {
                            // Nobody watches: hold the dream until the player resumes it.
                            paused = true;
                        }
                    }
                    Event::Restart => {
                        if let Some(l) = live.take() {
                            report
                                .episodes
                                .push((n, l.writer.steps(), "aborted".into()));
                            l.writer.finish("aborted")?;
                            n += 1;
                            live = if n < episodes {
                                Some(run.open(n)?)
                            } else {
                                None
                            };
                            rng = run.sampler(n);
                        }
                    }
                }
                if running != (live.is_some() && pages > 0 && !paused) {
                    sched = Instant::now();
                    next_tick = sched;
                } else if running && kb.action != before {
                    next_tick = pull_forward(sched, period, Instant::now());
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if let Some(l) = live.as_mut() {
            l.writer.tick()?;
        }
        let running = live.is_some() && pages > 0 && !paused;
        if running && Instant::now() >= next_tick {
            sched += period;
            // Far behind (a stall): do not burst to catch up.
            if Instant::now() > sched + 5 * period {
                sched = Instant::now() + period;
            }
            next_tick = sched;
            if let Some(l) = live.as_mut() {
                let a = kb.action;
                run.step_all(std::slice::from_mut(l), &[a], &mut rng)?;
                report.steps += 1;
                if l.writer.steps() >= steps {
                    if let Some(l) = live.take() {
                        report
                            .episodes
                            .push((n, l.writer.steps(), "time_limit".into()));
                        l.writer.finish("time_limit")?;
                    }
                    n += 1;
                    live = if n < episodes {
                        Some(run.open(n)?)
                    } else {
                        None
                    };
                    rng = run.sampler(n);
                }
            }
            changed = true;
        }
        if changed {
            push(&live, n, paused, &mut seq, &kb);
        }
        if live.is_none() && episodes <= n {
            break;
        }
    }
    if let Some(l) = live.take() {
        report
            .episodes
            .push((n, l.writer.steps(), "aborted".into()));
        l.writer.finish("aborted")?;
    }
    Ok(report)
}

/// A shared slot for the address the page was bound to (for tests and the log line).
pub type Bound = Arc<Mutex<Option<SocketAddr>>>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_key_pulls_the_due_step_forward_by_at_most_half_a_period() {
        let p = Duration::from_millis(20);
        let t0 = Instant::now();
        let sched = t0 + p;
        // Early in the period: the step waits until half a period before the clock's tick.
        assert_eq!(
            pull_forward(sched, p, t0 + Duration::from_millis(2)),
            t0 + p / 2
        );
        // In the second half: at once.
        let now = t0 + Duration::from_millis(13);
        assert_eq!(pull_forward(sched, p, now), now);
        // Past the tick (the loop was busy): at once, never later than the tick itself.
        assert_eq!(pull_forward(sched, p, t0 + 2 * p), sched);
    }
}
