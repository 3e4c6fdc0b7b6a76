//! The binary's bus module: before a session plays, when asked (`--check-bus`), it joins the
//! group, looks for a live `world-model` service and compares the content hash of the
//! `model-version` it publishes with the checkpoint's. A mismatch is refused with one line
//! naming both hashes (dream play embeds its own copy of the model, so D must say which model
//! dreamt it, and the group must agree); no service in the group means nothing to compare.

use std::time::Duration;

use anyhow::{Context, bail};
use dropj_bus::{Bus, BusArgs};
use dropj_protocol::msg::WmModelVersion;

/// How long to wait for a live service's `model-version` (it is published every few seconds).
const VERSION_WAIT: Duration = Duration::from_secs(12);

/// Checks `hash` (of the checkpoint at `checkpoint`) against every live world-model service of
/// the group; returns the instances that agreed.
pub async fn check_model_version(
    args: &BusArgs,
    checkpoint: &str,
    hash: &str,
) -> anyhow::Result<Vec<String>> {
    let bus = Bus::open("dream-play", args)
        .await
        .context("joining the group to check the world model's version")?;
    let live = dropj_bus::alive(bus.session(), Some(&args.group), Duration::from_secs(2))
        .await
        .context("listing the group's processes")?;
    let models: Vec<_> = live
        .into_iter()
        .filter(|a| a.service == "world-model")
        .collect();
    let mut agreed = Vec::new();
    for m in &models {
        let key = format!("dropj/{}/world-model/{}/model-version", m.group, m.instance);
        let sub = bus.subscribe::<WmModelVersion>(&key).await?;
        let got = tokio::time::timeout(VERSION_WAIT, sub.recv()).await;
        let Ok(Some(v)) = got else {
            bail!(
                "world-model service {} published no model-version within {VERSION_WAIT:?}",
                m.instance
            );
        };
        if v.msg.content_hash != hash {
            bail!(
                "model mismatch: world-model service {} serves {} but --checkpoint {checkpoint} \
                 is {hash}; use the served checkpoint ({}) or restart the service with this one",
                m.instance,
                v.msg.content_hash,
                v.msg.checkpoint
            );
        }
        agreed.push(m.instance.clone());
    }
    bus.close().await?;
    if models.is_empty() {
        tracing::info!(group = %args.group, "no world-model service in the group: nothing to compare");
    }
    Ok(agreed)
}
