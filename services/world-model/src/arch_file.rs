//! `--config`: an architecture by preset name, or from a file (TOML, or JSON such as the
//! `arch` of a checkpoint manifest), validated.

use anyhow::Context;
use dropj_model_wm::checkpoint;
use dropj_model_wm::config::ArchConfig;

/// A preset by name, or an architecture file (TOML, or JSON such as the `arch` of a manifest).
pub fn load_arch(config: &str) -> anyhow::Result<ArchConfig> {
    if let Some(a) = ArchConfig::preset(config) {
        return Ok(a);
    }
    let path = std::path::Path::new(config);
    if !path.is_file() {
        anyhow::bail!(
            "--config {config:?} is neither a preset ({}) nor a file",
            ArchConfig::PRESETS.join(", ")
        );
    }
    let text = std::fs::read_to_string(path).with_context(|| config.to_string())?;
    let arch: ArchConfig = if config.ends_with(".json") {
        let v: serde_json::Value =
            serde_json::from_str(&text).with_context(|| config.to_string())?;
        // a checkpoint manifest (`world-model.json`): take its architecture
        let v = match v.get("format").and_then(|f| f.as_str()) {
            Some(checkpoint::FORMAT) => v.get("arch").cloned().unwrap_or(serde_json::Value::Null),
            _ => v,
        };
        serde_json::from_value(v).with_context(|| config.to_string())?
    } else {
        toml::from_str(&text).with_context(|| config.to_string())?
    };
    arch.validate()
        .map_err(|e| anyhow::anyhow!("{config}: invalid architecture: {e}"))?;
    Ok(arch)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dropj_model_wm::config::TrainConfig;

    #[test]
    fn config_is_a_preset_or_an_architecture_file() {
        assert_eq!(load_arch("cr").expect("preset"), ArchConfig::cr());
        let tmp_dir = tempfile::tempdir().expect("temp dir");
        let dir = tmp_dir.path().to_path_buf();
        std::fs::create_dir_all(&dir).expect("dir");
        let mut a = ArchConfig::quick();
        a.name = "quick-direct".into();
        a.mdn.residual = false;
        let json = dir.join("a.json");
        std::fs::write(&json, serde_json::to_string(&a).expect("json")).expect("write");
        assert_eq!(
            load_arch(json.to_str().expect("utf-8")).expect("json file"),
            a
        );
        let toml_path = dir.join("a.toml");
        std::fs::write(&toml_path, toml::to_string(&a).expect("toml")).expect("write");
        assert_eq!(
            load_arch(toml_path.to_str().expect("utf-8")).expect("toml file"),
            a
        );
        let manifest = dir.join("world-model.json");
        let m = checkpoint::Manifest::new(a.clone(), TrainConfig::default());
        std::fs::write(&manifest, serde_json::to_string(&m).expect("json")).expect("write");
        assert_eq!(
            load_arch(manifest.to_str().expect("utf-8")).expect("manifest"),
            a
        );
        a.vae.decoder.pop();
        std::fs::write(&json, serde_json::to_string(&a).expect("json")).expect("write");
        let e = load_arch(json.to_str().expect("utf-8")).expect_err("broken decoder");
        assert!(e.to_string().contains("invalid architecture"), "{e}");
        let e = load_arch("no-such-preset").expect_err("neither");
        assert!(e.to_string().contains("neither a preset"), "{e}");
    }
}
