//! `dropj-reward serve` on loopback against a stand-in broker (this test's own bus session, not
//! the feedback broker): the trainer reads the 71 committed labels through `labels-all` in two
//! pages (one of them refused: another world model), trains version 1, announces it on
//! `reward-model-version`, then takes 20 labels published on `labels` and announces version 2.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use dropj_bus::{Bus, BusArgs};
use dropj_model_reward::checkpoint;
use dropj_protocol::msg::{
    FeedbackLabel, Header, LabelBatch, LabelSegment, LabelsRequest, RewardModelVersion,
};
use dropj_protocol::topics::feedback;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DIM: usize = 8;
const K: usize = 5;

/// Kills the trainer when the test ends, also when an assertion fails.
struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn label(id: u64, rng: &mut ChaCha8Rng) -> FeedbackLabel {
    let mut seg = || {
        let mut rows = Vec::new();
        let mut grass = 0;
        for _ in 0..K {
            let g = rng.random_bool(0.4);
            grass += i32::from(g);
            rows.push(f32::from(u8::from(g)));
            rows.extend((1..DIM).map(|_| rng.random_range(-1.0f32..1.0)));
        }
        (rows, grass)
    };
    let (a, ga) = seg();
    let (b, gb) = seg();
    FeedbackLabel {
        label_id: id,
        query_id: format!("q{id:06}"),
        protocol: "drope".into(),
        labeller: "synth-0".into(),
        mu: match ga.cmp(&gb) {
            std::cmp::Ordering::Less => 1.0,
            std::cmp::Ordering::Greater => 0.0,
            std::cmp::Ordering::Equal => 0.5,
        },
        kind: FeedbackLabel::KIND_PREF,
        segment_a: LabelSegment {
            file: "dream-0001.mcap".into(),
            episode: 0,
            start: 0,
            length: K as u32,
        },
        segment_b: LabelSegment::default(),
        wm_hash: "wm-1".into(),
        k: K as u32,
        dim: DIM as u32,
        rows_a: a,
        rows_b: b,
        ..FeedbackLabel::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_reads_every_label_trains_and_retrains_on_new_ones() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut args = BusArgs::loopback("rwserve", "fb0", &endpoint);
    args.connect.clear();
    args.listen = vec![endpoint.clone()];
    let broker = Bus::open("feedback-broker", &args).await.expect("open");

    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut committed: Vec<FeedbackLabel> = (1..=71).map(|id| label(id, &mut rng)).collect();
    committed[30].wm_hash = "wm-other".into();
    let later: Vec<FeedbackLabel> = (72..=91).map(|id| label(id, &mut rng)).collect();

    let server = broker
        .serve::<LabelsRequest, LabelBatch>(&broker.addr().topic(feedback::LABELS_ALL.name))
        .await
        .expect("queryable");
    let pages = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let pages_seen = pages.clone();
    let all = committed.clone();
    tokio::spawn(async move {
        while let Some(q) = server.next().await {
            pages_seen.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            let max = q.req.max_labels.clamp(1, feedback::LABELS_PAGE_MAX) as usize;
            let page: Vec<FeedbackLabel> = all
                .iter()
                .filter(|l| l.label_id > q.req.after_label_id)
                .take(max)
                .cloned()
                .collect();
            let last = page.last().map_or(q.req.after_label_id, |l| l.label_id);
            let reply = LabelBatch {
                header: Header::default(),
                more: all.iter().any(|l| l.label_id > last),
                last_label_id: last,
                total: all.len() as u64,
                labels: page,
            };
            let _ = q.reply(&reply).await;
        }
    });
    let labels_pub = broker.publisher(feedback::LABELS).await.expect("publisher");
    let versions = broker
        .subscribe::<RewardModelVersion>("dropj/rwserve/reward-trainer/*/reward-model-version")
        .await
        .expect("subscribe");

    let out = tempfile::tempdir().expect("tempdir");
    let _child = KillOnDrop(
        Command::new(env!("CARGO_BIN_EXE_dropj-reward"))
            .args(["serve", "--group", "rwserve", "--instance", "rt0"])
            .args(["--connect", &endpoint])
            .args(["--input", "8", "--segment", "5", "--epochs", "30"])
            .args(["--retrain-every", "20", "--broker", "fb0"])
            .arg("--out")
            .arg(out.path())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start dropj-reward serve"),
    );

    let next_version = |want_last: u64| {
        let versions = &versions;
        async move {
            let deadline = Instant::now() + Duration::from_secs(90);
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                let got = tokio::time::timeout(left, versions.recv())
                    .await
                    .expect("no reward-model-version in 90 s")
                    .expect("session open");
                if got.msg.last_label_id == want_last {
                    return got.msg;
                }
            }
        }
    };
    let v1 = next_version(71).await;
    assert_eq!(v1.labels_refused, 1, "the label of another world model");
    assert_eq!(v1.wm_hash, "wm-1");
    let m1 = checkpoint::read_manifest(std::path::Path::new(&v1.checkpoint)).expect("v1");
    assert!(v1.checkpoint.ends_with("v0001"), "{}", v1.checkpoint);
    assert_eq!(m1.content_hash, v1.content_hash);
    assert_eq!(
        m1.label_count + m1.metrics["heldout_pairs"] as usize,
        70,
        "every committed label but the refused one"
    );
    assert!(
        pages.load(std::sync::atomic::Ordering::SeqCst) >= 2,
        "two pages"
    );

    for l in &later {
        labels_pub.put(l).await.expect("publish");
    }
    let v2 = next_version(91).await;
    assert!(v2.checkpoint.ends_with("v0002"), "{}", v2.checkpoint);
    assert_ne!(v2.content_hash, v1.content_hash);
    let m2 = checkpoint::read_manifest(std::path::Path::new(&v2.checkpoint)).expect("v2");
    assert_eq!(m2.label_count + m2.metrics["heldout_pairs"] as usize, 90);
    assert!(
        std::path::Path::new(&v2.checkpoint)
            .join(dropj_reward_trainer::curves::LOSS_PNG)
            .is_file()
    );
}
