//! The large view for people (`CarEnv::render_view`, tiny-skia) logs nothing at warn or above.
//! tiny-skia warns "empty paths and horizontal/vertical lines cannot be filled" for every
//! polygon without area it is given (an indicator bar at zero, a wheel stripe seen edge on);
//! `serve --realtime` and `play` used to log that about 110 times a second. This test installs a
//! `log` logger (the crate tiny-skia logs through) and renders views of every env kind, standing
//! still and driving, in its own process.

use dropj_env::Env;
use dropj_protocol::msg::CarAction;
use dropj_simulator::{CarEnv, EnvKind, SimConfig};
use std::sync::Mutex;

/// Every record at warn or above, as `target: message`.
static WARNINGS: Mutex<Vec<String>> = Mutex::new(Vec::new());

struct Capture;

impl log::Log for Capture {
    fn enabled(&self, m: &log::Metadata<'_>) -> bool {
        m.level() <= log::Level::Warn
    }
    fn log(&self, r: &log::Record<'_>) {
        if self.enabled(r.metadata())
            && let Ok(mut w) = WARNINGS.lock()
        {
            w.push(format!("{}: {}", r.target(), r.args()));
        }
    }
    fn flush(&self) {}
}

static CAPTURE: Capture = Capture;

#[test]
fn rendering_views_logs_no_warning() {
    log::set_logger(&CAPTURE).expect("the only logger of this test binary");
    log::set_max_level(log::LevelFilter::Warn);
    // The capture works: a warning through `log` is seen.
    log::warn!("probe");
    assert_eq!(
        WARNINGS.lock().expect("lock").len(),
        1,
        "the capture is not installed"
    );
    WARNINGS.lock().expect("lock").clear();

    let mut views = 0;
    for kind in [EnvKind::Cr, EnvKind::OcrChuck, EnvKind::OcrCars] {
        let mut env = CarEnv::new(SimConfig::for_kind(kind));
        env.reset(Some(2)).expect("reset");
        // At reset every indicator bar is zero and the wheels have not turned.
        assert!(env.render_view(512).is_some());
        views += 1;
        for i in 0..150 {
            let action = CarAction {
                steer: if i < 60 {
                    0.0
                } else {
                    ((i as f32) * 0.07).sin()
                },
                gas: if i < 120 { 0.8 } else { 0.0 },
                brake: if i >= 120 { 0.5 } else { 0.0 },
            };
            env.step(&action).expect("step");
            if i % 3 == 0 {
                assert!(env.render_view(256).is_some());
                views += 1;
            }
        }
    }
    let warnings = WARNINGS.lock().expect("lock").clone();
    assert!(
        warnings.is_empty(),
        "{} warnings over {views} views, first: {:?}",
        warnings.len(),
        warnings.first()
    );
}
