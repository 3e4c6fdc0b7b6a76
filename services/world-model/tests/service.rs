//! `dropj-world-model serve` on loopback, driven through the bus from this test: encode →
//! decode, a few dream steps (batched and single, compared with the in-process model on the
//! same checkpoint), the model-version topic, and bad requests that are refused while the
//! service keeps answering. The serve process is ended by a drop guard, also on failure.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use burn::prelude::*;
use dropj_bus::{Bus, BusArgs, BusError};
use dropj_model_wm::checkpoint::{self, Manifest};
use dropj_model_wm::config::{ArchConfig, TrainConfig};
use dropj_model_wm::model::WorldModel;
use dropj_protocol::msg::{
    CarAction, WmDecode, WmDecodeReply, WmDreamReset, WmDreamState, WmDreamStep, WmEncode,
    WmEncodeReply, WmModelVersion,
};
use dropj_protocol::topics::world_model as topics;
use dropj_tests::{Kill, free_port};

fn write_checkpoint(dir: &Path) -> (WorldModel, String) {
    let device = Device::flex();
    let mut arch = ArchConfig::quick();
    arch.mdn.hidden = 32;
    let model = WorldModel::new(&arch, &device).expect("model");
    let manifest = Manifest::new(arch, TrainConfig::default());
    let hash = checkpoint::save(dir, &model, &manifest).expect("save");
    (model, hash)
}

fn frame(shift: usize) -> Vec<u8> {
    (0..84 * 84 * 3)
        .map(|i| ((i / 3 + shift) % 84 * 3) as u8)
        .collect()
}

#[test]
fn serve_answers_encode_decode_dream_steps_and_survives_bad_requests() {
    let tmp_dir = tempfile::tempdir().expect("temp dir");
    let dir = tmp_dir.path().to_path_buf();
    let (model, hash) = write_checkpoint(&dir);
    let listen = format!("tcp/127.0.0.1:{}", free_port());
    let child = Command::new(env!("CARGO_BIN_EXE_dropj-world-model"))
        .arg("serve")
        .arg("--checkpoint")
        .arg(&dir)
        .args([
            "--group",
            "wmtest",
            "--instance",
            "wm0",
            "--version-every-secs",
            "0.5",
        ])
        .args(["--listen", &listen])
        .args(["--connect", &format!("tcp/127.0.0.1:{}", free_port())])
        .stdout(Stdio::null())
        .spawn()
        .expect("start serve");
    let _guard = Kill(child);

    let rt = tokio::runtime::Runtime::new().expect("runtime");
    rt.block_on(async {
        let bus = Bus::open("wm-client", &BusArgs::loopback("wmtest", "client", &listen))
            .await
            .expect("bus");
        let base = "dropj/wmtest/world-model/wm0";
        let key = |t: &str| format!("{base}/{t}");
        let versions = bus
            .subscribe::<WmModelVersion>(&key(topics::MODEL_VERSION.name))
            .await
            .expect("subscribe");
        let t = Duration::from_secs(10);

        // wait until the service answers (it loads the checkpoint first)
        let enc_req = WmEncode {
            count: 2,
            size_px: 84,
            rgb: [frame(0), frame(7)].concat(),
        };
        let start = Instant::now();
        let enc: WmEncodeReply = loop {
            match bus
                .query(&key(topics::ENCODE.name), &enc_req, Duration::from_secs(2))
                .await
            {
                Ok(r) => break r,
                Err(BusError::NoReply { .. }) if start.elapsed() < Duration::from_secs(60) => {
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
                Err(e) => panic!("service never answered: {e}"),
            }
        };
        assert_eq!(enc.model_hash, hash);
        assert_eq!((enc.count, enc.z_dim, enc.mu.len()), (2, 32, 64));
        // the same weights in-process give the same latents
        let refs: Vec<&[u8]> = enc_req.rgb.chunks(84 * 84 * 3).collect();
        let local = model
            .encode_mu(dropj_model_wm::frames::frames_to_tensor(
                &refs,
                84,
                &Device::flex(),
            ))
            .expect("local encode");
        let diff = local
            .iter()
            .zip(&enc.mu)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(diff < 1e-4, "bus and in-process μ differ by {diff}");

        let dec: WmDecodeReply = bus
            .query(
                &key(topics::DECODE.name),
                &WmDecode {
                    count: 2,
                    z: enc.mu.clone(),
                },
                t,
            )
            .await
            .expect("decode");
        assert_eq!(
            (dec.count, dec.size_px, dec.rgb.len()),
            (2, 84, 2 * 84 * 84 * 3)
        );

        // two sessions, reset from a frame and from a latent
        let r1: WmDreamState = bus
            .query(
                &key(topics::DREAM_RESET.name),
                &WmDreamReset {
                    session: "a".into(),
                    size_px: 84,
                    frame: frame(0),
                    mode: WmDreamReset::MODE_MEAN,
                    temperature: 0.1,
                    ..Default::default()
                },
                t,
            )
            .await
            .expect("reset a");
        assert_eq!(r1.step, 0);
        assert_eq!(r1.z.len(), 32);
        let r2: WmDreamState = bus
            .query(
                &key(topics::DREAM_RESET.name),
                &WmDreamReset {
                    session: "b".into(),
                    z: enc.mu[32..].to_vec(),
                    mode: WmDreamReset::MODE_SAMPLE,
                    temperature: 1.0,
                    seed: 5,
                    ..Default::default()
                },
                t,
            )
            .await
            .expect("reset b");
        assert_eq!((r2.c.len(), r2.h.len()), (32, 32));
        let act = CarAction {
            steer: 0.3,
            gas: 1.0,
            brake: 0.0,
        };
        let step_key = key(topics::DREAM_STEP.name);
        // several steps of both sessions at once (batched by the service when they meet)
        for k in 1..=3u32 {
            let (ra, rb) = (
                WmDreamStep {
                    session: "a".into(),
                    action: act,
                },
                WmDreamStep {
                    session: "b".into(),
                    action: act,
                },
            );
            let qa = bus.query::<WmDreamStep, WmDreamState>(&step_key, &ra, t);
            let qb = bus.query::<WmDreamStep, WmDreamState>(&step_key, &rb, t);
            let (sa, sb) = tokio::join!(qa, qb);
            let (sa, sb) = (sa.expect("step a"), sb.expect("step b"));
            assert_eq!((sa.step, sb.step), (k, k));
            assert_eq!(sa.frame.len(), 84 * 84 * 3);
            assert!(sa.z.iter().chain(&sa.h).all(|v| v.is_finite()));
        }

        // bad requests: refused with an error reply, the service keeps answering
        let bad_size = bus
            .query::<WmDecode, WmDecodeReply>(
                &key(topics::DECODE.name),
                &WmDecode {
                    count: 2,
                    z: vec![0.0; 5],
                },
                t,
            )
            .await;
        assert!(
            matches!(bad_size, Err(BusError::Remote { .. })),
            "{bad_size:?}"
        );
        let nan = bus
            .query::<WmDreamStep, WmDreamState>(
                &step_key,
                &WmDreamStep {
                    session: "a".into(),
                    action: CarAction {
                        steer: f32::NAN,
                        gas: 0.0,
                        brake: 0.0,
                    },
                },
                t,
            )
            .await;
        assert!(matches!(nan, Err(BusError::Remote { .. })), "{nan:?}");
        let unknown = bus
            .query::<WmDreamStep, WmDreamState>(
                &step_key,
                &WmDreamStep {
                    session: "nobody".into(),
                    action: act,
                },
                t,
            )
            .await;
        match &unknown {
            Err(BusError::Remote { message, .. }) => assert!(message.contains("unknown session")),
            other => panic!("unknown session answered {other:?}"),
        }
        // not even a WmDreamStep: the bus layer refuses it
        let garbage = bus
            .query::<WmDecode, WmDreamState>(&step_key, &WmDecode::default(), t)
            .await;
        assert!(garbage.is_err(), "{garbage:?}");
        let after: WmDreamState = bus
            .query(
                &step_key,
                &WmDreamStep {
                    session: "a".into(),
                    action: act,
                },
                t,
            )
            .await
            .expect("still serving");
        assert_eq!(after.step, 4, "refused steps must not advance the session");

        // the model-version topic names the served weights and counts the refusals
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let v = tokio::time::timeout(Duration::from_secs(5), versions.recv())
                .await
                .expect("model-version within 5 s")
                .expect("subscriber open");
            assert_eq!(v.msg.content_hash, hash);
            assert_eq!(v.msg.preset, "quick");
            if v.msg.refused >= 3 {
                assert!(v.msg.answered >= 10, "{:?}", v.msg);
                break;
            }
            assert!(
                Instant::now() < deadline,
                "refusals never counted: {:?}",
                v.msg
            );
        }
        bus.close().await.expect("close");
    });
}
