//! Checkpoints written before the model crates were split off their trainers (by the
//! `dropj-world-model` and `dropj-reward-trainer` libraries of 2e9e7a9, into
//! `tests/fixtures/pre-split/`) load unchanged through the model crates, belong together, and
//! save back byte for byte: the file format is the same.

use burn::prelude::Device;
use dropj_model_reward::checkpoint as rck;
use dropj_model_wm::checkpoint as wck;
use dropj_model_wm::hostnet::HostWorldModel;
use dropj_tests::workspace_root;

const WM_HASH: &str = "4d0f0cc85d976e838d8e3ec85e974786025ac9352eff114e5346ad30e164b0e6";
const REWARD_HASH: &str = "1030d61c46c92eb1c95eaec340ec7c68b2f731354a2c76329e688b66a4472d86";

#[test]
fn checkpoints_from_before_the_split_load_and_save_back_unchanged() {
    let dir = workspace_root().join("tests/fixtures/pre-split");
    let device = Device::flex();
    let (wm, wm_manifest) = wck::load(&dir.join("wm"), None, &device).expect("world model loads");
    assert_eq!(wm_manifest.content_hash, WM_HASH);
    let host = HostWorldModel::from_burn(&wm).expect("the planner's host-side copy");
    assert_eq!(host.state_dim() + 3, wm.z_dim() + 2 * wm.hidden() + 3);

    let (reward, r_manifest) = rck::load(&dir.join("reward"), Some(67)).expect("reward loads");
    assert_eq!(r_manifest.content_hash, REWARD_HASH);
    assert_eq!(r_manifest.world_model_hash().as_deref(), Some(WM_HASH));
    assert_eq!(reward.input(), wm.z_dim() + 2 * wm.hidden() + 3);

    // Saved again by today's code, the weights hash the same.
    let tmp = tempfile::tempdir().expect("tmp");
    let again = wck::save(&tmp.path().join("wm"), &wm, &wm_manifest).expect("save wm");
    assert_eq!(again, WM_HASH);
    let again = rck::save(&tmp.path().join("reward"), &reward, &r_manifest).expect("save reward");
    assert_eq!(again, REWARD_HASH);
    // And a checkpoint that does not fit is still refused.
    assert!(rck::load(&dir.join("reward"), Some(68)).is_err());
}
