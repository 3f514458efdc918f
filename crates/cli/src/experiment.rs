//! Loading experiment files: TOML text → overrides (`--set key.path=value`) → validated
//! [`ExperimentConfig`]. Every error names the file, key or value.

use anyhow::{anyhow, bail, Context, Result};
use cppo_algo::ExperimentConfig;
use serde::de::DeserializeOwned;
use std::path::Path;

/// One `--set key.path=value` override; the value is TOML (`3`, `1e-4`, `true`, `"pid"`,
/// `[64, 64]`), bare words are taken as strings.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    /// Dotted key, e.g. `algo.lagrange.kp`.
    pub key: String,
    /// Parsed value.
    pub value: toml::Value,
    /// As written, for messages.
    pub text: String,
}

/// Parses `key.path=value`.
pub fn parse_override(s: &str) -> Result<Override> {
    let (key, raw) = s
        .split_once('=')
        .ok_or_else(|| anyhow!("--set {s:?}: expected key.path=value"))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(|p| p.trim().is_empty()) {
        bail!("--set {s:?}: the key {key:?} is not a dotted path like algo.pi_lr");
    }
    let raw = raw.trim();
    let value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").expect("parsed key"),
        Err(_) => toml::Value::String(raw.to_string()),
    };
    Ok(Override {
        key: key.to_string(),
        value,
        text: s.to_string(),
    })
}

/// Applies an override to a TOML table, creating intermediate tables.
pub fn apply_override(root: &mut toml::Table, o: &Override) -> Result<()> {
    let parts: Vec<&str> = o.key.split('.').map(str::trim).collect();
    let mut table = root;
    for (i, p) in parts.iter().enumerate() {
        if i + 1 == parts.len() {
            table.insert(p.to_string(), o.value.clone());
            return Ok(());
        }
        let entry = table
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        table = match entry {
            toml::Value::Table(t) => t,
            _ => bail!(
                "--set {}: {} is a value, not a table",
                o.text,
                parts[..=i].join(".")
            ),
        };
    }
    Ok(())
}

/// Largest settings file read (bytes): a real one is a few KiB; a device such as `/dev/zero`
/// or a huge file is refused instead of filling the memory.
pub const MAX_SETTINGS_BYTES: u64 = 16 << 20;

/// The text of a settings file, at most [`MAX_SETTINGS_BYTES`] long.
fn read_text_capped(path: &Path) -> Result<String> {
    use std::io::Read;
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_SETTINGS_BYTES + 1).read_to_end(&mut bytes))
        .with_context(|| format!("cannot read {}", path.display()))?;
    if bytes.len() as u64 > MAX_SETTINGS_BYTES {
        bail!(
            "{}: longer than {} MiB, not a settings file",
            path.display(),
            MAX_SETTINGS_BYTES >> 20
        );
    }
    String::from_utf8(bytes)
        .map_err(|e| anyhow!("cannot read {}: not UTF-8 text ({e})", path.display()))
}

/// Reads a TOML file into `T`, with the file's name and TOML's line and column in errors.
pub fn read_toml<T: DeserializeOwned>(path: &Path) -> Result<(T, toml::Table)> {
    let text = read_text_capped(path)?;
    let table: toml::Table = toml::from_str(&text)
        .map_err(|e| anyhow!("{}: {}", path.display(), one_line(&e, &text)))?;
    let value: T = toml::from_str(&text)
        .map_err(|e| anyhow!("{}: {}", path.display(), one_line(&e, &text)))?;
    Ok((value, table))
}

/// TOML's error message on one line, prefixed with its line and column in `text`.
pub fn one_line(e: &toml::de::Error, text: &str) -> String {
    let msg = e.message().trim().replace('\n', " ");
    match e.span() {
        Some(span) => {
            let before = text.get(..span.start).unwrap_or(text);
            let line = before.matches('\n').count() + 1;
            let col = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
            format!("line {line}, column {col}: {msg}")
        }
        None => msg,
    }
}

/// Deserialises a table after overrides; errors name the overrides.
pub fn from_table<T: DeserializeOwned>(table: toml::Table, origin: &str) -> Result<T> {
    toml::Value::Table(table)
        .try_into()
        .map_err(|e: toml::de::Error| anyhow!("{origin}: {}", e.message().replace('\n', " ")))
}

/// Loads an experiment file (or the defaults when `path` is None), applies overrides and
/// validates.
pub fn load_experiment(path: Option<&Path>, overrides: &[Override]) -> Result<ExperimentConfig> {
    let (cfg, table, origin) = match path {
        Some(p) => {
            let (cfg, table) = read_toml::<ExperimentConfig>(p)?;
            (cfg, table, p.display().to_string())
        }
        None => (
            ExperimentConfig::default(),
            toml::Table::new(),
            "defaults".to_string(),
        ),
    };
    let cfg = apply_all(cfg, table, overrides, &origin)?;
    cfg.validate()
        .map_err(|e| anyhow!("{origin}: invalid setting: {e}"))?;
    // The validation points' keys are the CLI's (cppo robustness's): checked here, before a
    // run's folder is touched.
    crate::robustness::eval_point_configs(&cfg).with_context(|| origin.clone())?;
    Ok(cfg)
}

/// Applies overrides to a parsed config and its table.
pub fn apply_all(
    cfg: ExperimentConfig,
    mut table: toml::Table,
    overrides: &[Override],
    origin: &str,
) -> Result<ExperimentConfig> {
    if overrides.is_empty() {
        return Ok(cfg);
    }
    for o in overrides {
        apply_override(&mut table, o)?;
    }
    let names: Vec<&str> = overrides.iter().map(|o| o.text.as_str()).collect();
    from_table(
        table,
        &format!("{origin} with --set {}", names.join(" --set ")),
    )
}

/// Overrides applied to an already resolved config (resume, compare variants).
pub fn override_config(
    cfg: &ExperimentConfig,
    overrides: &[Override],
    origin: &str,
) -> Result<ExperimentConfig> {
    let table: toml::Table = toml::Table::try_from(cfg).context("serialising the config")?;
    let cfg = apply_all(cfg.clone(), table, overrides, origin)?;
    cfg.validate()
        .map_err(|e| anyhow!("{origin}: invalid setting: {e}"))?;
    Ok(cfg)
}

/// Writes `bytes` to `path` with the project's one writer, [`cppo_nets::atomic`]: a regular
/// file is replaced atomically (temporary file, fsync, rename, fsync of the folder), a FIFO or
/// device is written through, a symlink is followed; errors name the file and the OS error.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    Ok(cppo_nets::atomic::write_atomic(path, bytes)?)
}

/// Creates an output folder, or explains why it cannot.
pub fn ensure_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create the output folder {}", dir.display()))?;
    let probe = dir.join(format!(".cppo-write-test.tmp-{}-0", std::process::id()));
    std::fs::write(&probe, b"")
        .with_context(|| format!("the output folder {} is not writable", dir.display()))?;
    let _ = std::fs::remove_file(probe);
    // Temporary files of writers that were killed (kill -9, power cut) are debris.
    cppo_nets::atomic::remove_stale_temps(dir)
        .with_context(|| format!("cannot clean the output folder {}", dir.display()))?;
    Ok(())
}
