//! Task settings from Python keyword arguments: the keys of the TOML `[env]` section, merged
//! over the defaults, deserialised by the env crate's serde structs and checked by its
//! `validate()`, so a Python user and a TOML file get the same keys and the same errors.
//!
//! The merge works on `toml::Value`s (not JSON) because the defaults hold infinities
//! (`termination.max_goal_distance`), which TOML can represent and JSON cannot.

use cppo_env::EnvConfig;
use toml::Value;

/// One override: the key path below `env` (e.g. `["reward", "crash_penalty"]`) and its value.
pub type Override = (Vec<String>, Value);

/// The default task as a TOML table.
pub fn default_table() -> toml::Table {
    match Value::try_from(EnvConfig::default()) {
        Ok(Value::Table(t)) => t,
        // The default configuration always serialises to a table (a test checks it).
        other => unreachable!("EnvConfig::default() serialised to {other:?}"),
    }
}

/// The optional keys of `[env]`, left out of written configs at their defaults (so not in
/// [`default_table`]): a value for one is taken as given, and a key below an optional table
/// starts the table; serde then checks names and values (and asks for a table's fields).
const OPTIONAL_KEYS: [&[&str]; 20] = [
    &["obs", "goal_line"],
    &["obs", "waypoint"],
    &["obs", "waypoint_margin"],
    &["obs", "waypoint_lookahead"],
    &["obs", "waypoint_unreachable"],
    &["obs", "waypoint_climb_factor"],
    &["obs", "waypoint_hysteresis"],
    &["obs", "disturbance"],
    &["obs", "disturbance_tau"],
    &["obs", "action_delay"],
    &["obs", "frame"],
    &["velocity_limit"],
    &["reward", "speed"],
    &["reward", "approach"],
    &["reward", "distance"],
    &["reward", "rate_penalty"],
    &["reward", "tilt_penalty"],
    &["cost", "zone_margin"],
    &["obs", "safety_budget"],
    &["random", "block_line"],
];

fn key_name(path: &[String]) -> String {
    format!("env.{}", path.join("."))
}

/// Sets `path` to `value` in `table` (whose own path below `env` is `at`); a table value
/// merges key by key into a table, anything else replaces. Unknown keys are errors that name
/// the full key and list the known ones.
fn merge(
    table: &mut toml::Table,
    at: &[String],
    path: &[String],
    value: Value,
) -> Result<(), String> {
    let Some((head, rest)) = path.split_first() else {
        return Err(format!("{}: empty key", key_name(at)));
    };
    let here: Vec<String> = at.iter().chain([head]).cloned().collect();
    let optional = |path: &[String]| OPTIONAL_KEYS.iter().any(|o| o.iter().eq(path.iter()));
    if !table.contains_key(head) {
        if rest.is_empty() && (optional(at) || optional(&here)) {
            // An optional key, or a field of an optional table: serde checks it.
            table.insert(head.clone(), value);
            return Ok(());
        }
        if optional(&here) {
            table.insert(head.clone(), Value::Table(toml::Table::new()));
        }
    }
    let Some(slot) = table.get_mut(head) else {
        let known: Vec<&str> = table.keys().map(String::as_str).collect();
        return Err(format!(
            "{}: unknown key, expected one of {}",
            key_name(&here),
            known.join(", ")
        ));
    };
    match (slot, value) {
        (Value::Table(inner), value) if !rest.is_empty() => merge(inner, &here, rest, value),
        (_, _) if !rest.is_empty() => Err(format!(
            "{}: {} is not a table",
            key_name(&[here.clone(), rest.to_vec()].concat()),
            key_name(&here)
        )),
        (Value::Table(inner), Value::Table(new)) => {
            for (k, v) in new {
                merge(inner, &here, &[k], v)?;
            }
            Ok(())
        }
        (slot, value) => {
            *slot = value;
            Ok(())
        }
    }
}

/// Deserialises the merged table; an error names the key (toml reports the path of the
/// value that failed, e.g. ``in `cost.kind` ``).
fn deserialize(table: toml::Table) -> Result<EnvConfig, String> {
    Value::Table(table).try_into::<EnvConfig>().map_err(|e| {
        let text = e.to_string();
        let text = text.trim();
        match text.rsplit_once("\nin `") {
            Some((msg, path)) => format!("env.{}: {}", path.trim_end_matches('`'), msg.trim()),
            None => format!("env: {text}"),
        }
    })
}

/// The task with `overrides` applied over the defaults, checked like a `[env]` section.
/// Errors name the key (`env.reward.crash_penalty: …`).
pub fn env_config(overrides: &[Override]) -> Result<EnvConfig, String> {
    let mut table = default_table();
    for (path, value) in overrides {
        merge(&mut table, &[], path, value.clone())?;
    }
    let cfg = deserialize(table)?;
    cfg.validate().map_err(|e| e.to_string())?;
    Ok(cfg)
}

/// The task as TOML text (what checkpoints store as `[env]`).
pub fn to_toml(cfg: &EnvConfig) -> String {
    // Serialising a valid configuration cannot fail (a test round-trips every scenario).
    toml::to_string(cfg).unwrap_or_default()
}

/// The task back from [`to_toml`] text.
pub fn from_toml(text: &str) -> Result<EnvConfig, String> {
    let cfg: EnvConfig = toml::from_str(text).map_err(|e| format!("env: {e}"))?;
    cfg.validate().map_err(|e| e.to_string())?;
    Ok(cfg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use cppo_env::Scenario;

    fn ov(path: &str, v: Value) -> Override {
        (path.split('.').map(String::from).collect(), v)
    }

    #[test]
    fn defaults_and_overrides() {
        assert_eq!(env_config(&[]).unwrap(), EnvConfig::default());
        let cfg = env_config(&[
            ov("scenario", Value::String("random".into())),
            ov("reward.crash_penalty", Value::Float(3.5)),
            // An integer where a float is expected is accepted, as in a TOML file.
            ov("action_scale", Value::Integer(1)),
        ])
        .unwrap();
        assert_eq!(cfg.scenario, Scenario::Random);
        assert_eq!(cfg.reward.crash_penalty, 3.5);
        assert_eq!(
            cfg.reward.w_exp, 1.0,
            "other reward keys keep their defaults"
        );
        assert_eq!(cfg.action_scale, 1.0);
        let mut table = toml::Table::new();
        table.insert("goal_bonus".into(), Value::Float(2.0));
        let cfg = env_config(&[ov("reward", Value::Table(table))]).unwrap();
        assert_eq!((cfg.reward.goal_bonus, cfg.reward.w_dist), (2.0, 0.1));
    }

    #[test]
    fn errors_name_the_key() {
        let e = env_config(&[ov("reward.crash_penalti", Value::Float(1.0))]).unwrap_err();
        assert!(
            e.starts_with("env.reward.crash_penalti: unknown key"),
            "{e}"
        );
        assert!(e.contains("crash_penalty"), "lists the known keys: {e}");
        let e = env_config(&[ov("bogus", Value::Integer(1))]).unwrap_err();
        assert!(e.starts_with("env.bogus: unknown key"), "{e}");
        let e = env_config(&[ov("pyb_hz", Value::Integer(-5))]).unwrap_err();
        assert!(e.starts_with("env.pyb_hz: "), "{e}");
        let e = env_config(&[ov("scenario", Value::String("maze".into()))]).unwrap_err();
        assert!(e.starts_with("env.scenario: ") && e.contains("maze"), "{e}");
        let mut cost = toml::Table::new();
        cost.insert("kind".into(), Value::String("huge".into()));
        let e = env_config(&[ov("cost", Value::Table(cost))]).unwrap_err();
        assert!(
            e.starts_with("env.cost.kind: unknown variant `huge`"),
            "{e}"
        );
        // Range errors come from EnvConfig::validate, as for a TOML file.
        let e = env_config(&[ov("action_scale", Value::Float(2.0))]).unwrap_err();
        assert!(e.starts_with("env.action_scale: got 2, expected"), "{e}");
        let e = env_config(&[ov("reward.w_exp.x", Value::Float(2.0))]).unwrap_err();
        assert!(e.contains("env.reward.w_exp is not a table"), "{e}");
    }

    #[test]
    fn optional_keys_can_be_set_and_are_all_listed() {
        let cfg = env_config(&[
            ov("reward.speed.limit", Value::Float(1.0)),
            ov("reward.speed.weight", Value::Float(0.5)),
        ])
        .unwrap();
        let sp = cfg.reward.speed.expect("speed penalty set");
        assert_eq!((sp.limit, sp.weight), (1.0, 0.5));
        let e = env_config(&[ov("reward.speed.limit", Value::Float(1.0))]).unwrap_err();
        assert!(
            e.contains("env.reward.speed") && e.contains("weight"),
            "{e}"
        );
        let e = env_config(&[ov("reward.sped.limit", Value::Float(1.0))]).unwrap_err();
        assert!(e.starts_with("env.reward.sped: unknown key"), "{e}");
        let cfg = env_config(&[ov("random.block_line", Value::Float(0.5))]).unwrap();
        assert_eq!(cfg.random.block_line, 0.5);
        let cfg = env_config(&[
            ov("action", Value::String("velocity".into())),
            ov("velocity_limit", Value::Float(1.5)),
            ov("reward.approach.decel", Value::Float(2.0)),
            ov("reward.approach.margin", Value::Float(0.4)),
            ov("reward.approach.weight", Value::Float(1.0)),
        ])
        .unwrap();
        assert_eq!(cfg.action, cppo_env::ActionMode::Velocity);
        assert_eq!(cfg.velocity_limit, 1.5);
        assert!(cfg.reward.approach.is_some());
        // Every key a full configuration has beyond the defaults is in OPTIONAL_KEYS.
        let mut full = EnvConfig::default();
        full.reward.speed = Some(cppo_env::SpeedPenalty {
            limit: 1.0,
            weight: 1.0,
        });
        full.reward.approach = Some(cppo_env::ApproachPenalty {
            decel: 2.0,
            margin: 0.4,
            weight: 1.0,
        });
        full.obs.safety_budget = Some(cppo_env::BudgetObs {
            limit: 5.0,
            gamma: 0.999,
        });
        full.random.block_line = 0.5;
        full.velocity_limit = 1.0;
        full.obs.frame = cppo_env::ObsFrame::Heading;
        full.obs.goal_line = true;
        full.obs.waypoint = true;
        full.obs.waypoint_margin = 0.2;
        full.obs.waypoint_lookahead = 2;
        full.obs.waypoint_unreachable = cppo_env::WaypointUnreachable::Escape;
        full.obs.waypoint_climb_factor = 2.0;
        full.obs.waypoint_hysteresis = 0.3;
        full.obs.disturbance = true;
        full.obs.disturbance_tau = 0.5;
        full.obs.action_delay = true;
        full.reward.distance = cppo_env::RewardDistance::SafePath;
        let defaults = default_table();
        let Ok(Value::Table(t)) = Value::try_from(full) else {
            panic!("serialises to a table")
        };
        for (section, inner) in &t {
            let (Value::Table(inner), Some(Value::Table(d))) = (inner, defaults.get(section))
            else {
                continue;
            };
            for key in inner.keys().filter(|k| !d.contains_key(*k)) {
                assert!(
                    OPTIONAL_KEYS.contains(&[section.as_str(), key.as_str()].as_slice()),
                    "{section}.{key} is optional but not in OPTIONAL_KEYS"
                );
            }
        }
        for key in t.keys().filter(|k| !defaults.contains_key(*k)) {
            assert!(
                OPTIONAL_KEYS.contains(&[key.as_str()].as_slice()),
                "{key} is optional but not in OPTIONAL_KEYS"
            );
        }
    }

    #[test]
    fn toml_round_trip() {
        for s in ["report", "crossing", "random", "custom"] {
            let cfg = env_config(&[ov("scenario", Value::String(s.into()))]).unwrap();
            assert_eq!(from_toml(&to_toml(&cfg)).unwrap(), cfg);
        }
    }
}
