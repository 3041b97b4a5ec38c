//! The plan: the DAG of stages an experiment asks for, with each stage's cache key.
//!
//! The DAG is built from outputs to inputs (DVC's way): every artifact has exactly one
//! producer; a stage named in the experiment pulls in the producers of its inputs. A stage's
//! key is the BLAKE3 of the canonical JSON of its name, code version, resolved config section
//! (plus the experiment seed if it uses one) and the keys of its inputs, so a change anywhere
//! upstream changes every key below it and nothing else.

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::config::{
    ConfigError, Experiment, Origin, ParamSpec, SectionSpec, Value, experiment_params,
};
use crate::stage::{Registry, Stage, StageConfig};
use crate::store::{Lookup, Manifest, Store};

/// Length of a key in hex characters (80 bits).
pub const KEY_HEX_LEN: usize = 20;

#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("artifact `{artifact}` is produced by both stage `{first}` and stage `{second}`")]
    DuplicateOutput {
        artifact: String,
        first: String,
        second: String,
    },
    #[error("stage `{stage}` reads artifact `{artifact}`, which no stage produces")]
    MissingProducer { stage: String, artifact: String },
    #[error("the stages form a cycle: {0}")]
    Cycle(String),
    #[error("the experiment names no stage; add a section for one of: {0}")]
    NoStages(String),
    #[error("unknown stage `{stage}` (in {context}); stages in this plan: {allowed}")]
    UnknownStage {
        stage: String,
        context: String,
        allowed: String,
    },
    #[error(transparent)]
    Config(#[from] ConfigError),
}

/// One stage of the plan.
#[derive(Clone)]
pub struct PlannedStage {
    pub stage: Arc<dyn Stage>,
    pub config: StageConfig,
    /// Input artifact name → index of its producer in [`Plan::stages`].
    pub inputs: BTreeMap<String, usize>,
    pub key: String,
}

impl PlannedStage {
    pub fn name(&self) -> &'static str {
        self.stage.name()
    }
    /// Input artifact name → key, as recorded in the manifest.
    pub fn input_keys(&self, plan: &Plan) -> BTreeMap<String, String> {
        self.inputs
            .iter()
            .map(|(a, i)| (a.clone(), plan.stages[*i].key.clone()))
            .collect()
    }
}

/// Stages in topological order.
#[derive(Clone)]
pub struct Plan {
    pub stages: Vec<PlannedStage>,
}

/// The config sections a registry declares, plus `[experiment]`.
pub fn section_specs(registry: &Registry) -> Vec<(String, Vec<ParamSpec>)> {
    let mut v = vec![("experiment".to_string(), experiment_params())];
    v.extend(
        registry
            .stages()
            .iter()
            .map(|s| (s.name().to_string(), s.params())),
    );
    v
}

/// Loads an experiment with the registry's specs.
pub fn load_experiment(
    registry: &Registry,
    path: &std::path::Path,
    overrides: &[String],
) -> Result<Experiment, ConfigError> {
    let specs = section_specs(registry);
    let refs: Vec<SectionSpec<'_>> = specs
        .iter()
        .map(|(n, p)| SectionSpec { name: n, params: p })
        .collect();
    Experiment::load(path, overrides, &refs)
}

impl Plan {
    pub fn build(registry: &Registry, exp: &Experiment) -> Result<Self, PlanError> {
        let mut producer: BTreeMap<&str, &Arc<dyn Stage>> = BTreeMap::new();
        for s in registry.stages() {
            for a in s.outputs() {
                if let Some(first) = producer.insert(a, s) {
                    return Err(PlanError::DuplicateOutput {
                        artifact: a.into(),
                        first: first.name().into(),
                        second: s.name().into(),
                    });
                }
            }
        }
        let targets: Vec<&str> = exp.named_sections.iter().map(String::as_str).collect();
        if targets.is_empty() {
            return Err(PlanError::NoStages(
                registry
                    .stages()
                    .iter()
                    .map(|s| s.name())
                    .collect::<Vec<_>>()
                    .join(", "),
            ));
        }
        // Depth-first from the targets, upstream first; colours catch cycles.
        let mut order: Vec<Arc<dyn Stage>> = Vec::new();
        let mut state: BTreeMap<&str, u8> = BTreeMap::new(); // 1 = on the stack, 2 = done
        fn visit<'a>(
            s: &'a Arc<dyn Stage>,
            producer: &BTreeMap<&str, &'a Arc<dyn Stage>>,
            state: &mut BTreeMap<&'a str, u8>,
            stack: &mut Vec<&'a str>,
            order: &mut Vec<Arc<dyn Stage>>,
        ) -> Result<(), PlanError> {
            match state.get(s.name()) {
                Some(2) => return Ok(()),
                Some(_) => {
                    let from = stack.iter().position(|n| *n == s.name()).unwrap_or(0);
                    let mut cycle: Vec<&str> = stack[from..].to_vec();
                    cycle.push(s.name());
                    return Err(PlanError::Cycle(cycle.join(" → ")));
                }
                None => {}
            }
            state.insert(s.name(), 1);
            stack.push(s.name());
            for a in s.inputs() {
                let p = producer.get(a).ok_or_else(|| PlanError::MissingProducer {
                    stage: s.name().into(),
                    artifact: a.into(),
                })?;
                visit(p, producer, state, stack, order)?;
            }
            stack.pop();
            state.insert(s.name(), 2);
            order.push(s.clone());
            Ok(())
        }
        for t in &targets {
            let s = registry.get(t).ok_or_else(|| PlanError::UnknownStage {
                stage: t.to_string(),
                context: "the experiment".into(),
                allowed: registry
                    .stages()
                    .iter()
                    .map(|s| s.name())
                    .collect::<Vec<_>>()
                    .join(", "),
            })?;
            visit(s, &producer, &mut state, &mut Vec::new(), &mut order)?;
        }
        let mut stages: Vec<PlannedStage> = Vec::with_capacity(order.len());
        for s in order {
            let config = StageConfig {
                stage: s.name().into(),
                values: exp.section(s.name()).cloned().unwrap_or_default(),
                seed: if s.uses_seed() { exp.seed() } else { 0 },
            };
            s.validate(&config).map_err(|e| {
                let origin = exp
                    .origins
                    .iter()
                    .find(|(k, _)| k.starts_with(&format!("{}.", s.name())))
                    .map(|(_, o)| o.clone())
                    .unwrap_or(Origin::File {
                        path: exp.path.clone(),
                        line: 1,
                    });
                PlanError::Config(ConfigError::Invalid {
                    origin,
                    message: e.to_string(),
                })
            })?;
            let mut inputs = BTreeMap::new();
            for a in s.inputs() {
                let i = stages
                    .iter()
                    .position(|p| p.stage.outputs().contains(&a))
                    .ok_or_else(|| PlanError::MissingProducer {
                        stage: s.name().into(),
                        artifact: a.into(),
                    })?;
                inputs.insert(a.to_string(), i);
            }
            let input_keys: BTreeMap<String, String> = inputs
                .iter()
                .map(|(a, i)| (a.clone(), stages[*i].key.clone()))
                .collect();
            let keyed = keyed_values(&config, &s.params());
            let key = cache_key(s.name(), s.version(), &keyed, s.uses_seed(), &input_keys);
            stages.push(PlannedStage {
                stage: s,
                config,
                inputs,
                key,
            });
        }
        Ok(Self { stages })
    }

    pub fn index(&self, name: &str) -> Option<usize> {
        self.stages.iter().position(|s| s.name() == name)
    }

    /// Indices of `name` and every stage that depends on it, directly or not.
    pub fn downstream_of(&self, name: &str) -> Result<Vec<usize>, PlanError> {
        let start = self.index(name).ok_or_else(|| PlanError::UnknownStage {
            stage: name.into(),
            context: "--force".into(),
            allowed: self
                .stages
                .iter()
                .map(|s| s.name())
                .collect::<Vec<_>>()
                .join(", "),
        })?;
        let mut hit = vec![false; self.stages.len()];
        hit[start] = true;
        for i in start + 1..self.stages.len() {
            if self.stages[i].inputs.values().any(|j| hit[*j]) {
                hit[i] = true;
            }
        }
        Ok((0..self.stages.len()).filter(|i| hit[*i]).collect())
    }
}

/// `config` without the settings that stay out of the cache key at their default
/// ([`crate::config::ParamSpec::unkeyed_at_default`]) where they hold it.
pub fn keyed_values(config: &StageConfig, params: &[crate::config::ParamSpec]) -> StageConfig {
    let mut keyed = config.clone();
    keyed.values.retain(|k, v| {
        params
            .iter()
            .find(|p| p.key == k.as_str())
            .is_none_or(|p| p.keyed(v))
    });
    keyed
}

/// BLAKE3 over the canonical JSON of what determines a stage's output: `config` as
/// [`keyed_values`] leaves it.
pub fn cache_key(
    stage: &str,
    version: u32,
    config: &StageConfig,
    uses_seed: bool,
    inputs: &BTreeMap<String, String>,
) -> String {
    let canonical = serde_json::json!({
        "stage": stage,
        "version": version,
        "config": config.values,
        "seed": if uses_seed { Some(config.seed) } else { None },
        "inputs": inputs,
    });
    // serde_json's maps are BTreeMaps here (no preserve_order), so the text is canonical.
    let text = canonical.to_string();
    blake3::hash(text.as_bytes()).to_hex()[..KEY_HEX_LEN].to_string()
}

/// Where a planned stage stands in the store.
#[derive(Debug, Clone, PartialEq)]
pub enum StageState {
    Cached,
    /// An earlier artifact of this stage exists under another key; the reasons say why.
    Stale(Vec<String>),
    Missing,
    Corrupt(String),
}

/// State of one stage, with committed shards of an interrupted run if any.
#[derive(Debug, Clone)]
pub struct StageStatus {
    pub name: String,
    pub key: String,
    pub state: StageState,
    pub committed_shards: usize,
}

/// `tampkit status`: cached / stale (why) / missing for each stage, reading only manifests.
pub fn status(plan: &Plan, store: &Store) -> Vec<StageStatus> {
    let mut out: Vec<StageStatus> = Vec::with_capacity(plan.stages.len());
    for p in &plan.stages {
        let name = p.name();
        let committed_shards = std::fs::read_dir(store.staging_dir(name, &p.key))
            .map(|d| {
                d.flatten()
                    .filter(|e| e.file_name().to_string_lossy().starts_with("shard-"))
                    .count()
            })
            .unwrap_or(0);
        let state = match store.lookup(name, &p.key, p.stage.version()) {
            Lookup::Complete(_) => StageState::Cached,
            Lookup::Corrupt(why) => StageState::Corrupt(why),
            Lookup::Missing => match store.manifests(name).first() {
                Some(prev) => StageState::Stale(stale_reasons(p, plan, prev, &out)),
                None => StageState::Missing,
            },
        };
        out.push(StageStatus {
            name: name.into(),
            key: p.key.clone(),
            state,
            committed_shards,
        });
    }
    out
}

/// Why the newest earlier artifact of a stage does not match the plan.
fn stale_reasons(
    p: &PlannedStage,
    plan: &Plan,
    prev: &Manifest,
    upstream: &[StageStatus],
) -> Vec<String> {
    let mut reasons = Vec::new();
    if prev.version != p.stage.version() {
        reasons.push(format!(
            "stage version {} → {}",
            prev.version,
            p.stage.version()
        ));
    }
    let keys: Vec<&String> = prev.config.keys().chain(p.config.values.keys()).collect();
    let mut seen = std::collections::BTreeSet::new();
    for k in keys {
        if !seen.insert(k) {
            continue;
        }
        let (a, b) = (prev.config.get(k), p.config.values.get(k));
        if a != b {
            let show =
                |v: Option<&Value>| v.map(|v| v.to_string()).unwrap_or_else(|| "(unset)".into());
            reasons.push(format!("{}.{k}: {} → {}", p.name(), show(a), show(b)));
        }
    }
    if p.stage.uses_seed() && prev.seed != Some(p.config.seed) {
        reasons.push(format!(
            "experiment.seed: {} → {}",
            prev.seed.map(|s| s.to_string()).unwrap_or("(unset)".into()),
            p.config.seed
        ));
    }
    for (artifact, key) in p.input_keys(plan) {
        if prev.inputs.get(&artifact) != Some(&key) {
            let why = upstream
                .iter()
                .find(|u| plan.stages[p.inputs[&artifact]].name() == u.name)
                .and_then(|u| match &u.state {
                    StageState::Stale(r) => Some(format!(" ({})", r.join("; "))),
                    _ => None,
                })
                .unwrap_or_default();
            reasons.push(format!("input {artifact} changed{why}"));
        }
    }
    if reasons.is_empty() {
        reasons.push("no complete artifact for this key".into());
    }
    reasons
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stage::{Inputs, ShardCtx, ShardOutcome, ShardSpec, StageError};

    struct Fake {
        name: &'static str,
        inputs: Vec<&'static str>,
        outputs: Vec<&'static str>,
    }
    impl Stage for Fake {
        fn name(&self) -> &'static str {
            self.name
        }
        fn version(&self) -> u32 {
            1
        }
        fn params(&self) -> Vec<ParamSpec> {
            vec![ParamSpec::int("n", 0, 10, 1, "n")]
        }
        fn inputs(&self) -> Vec<&'static str> {
            self.inputs.clone()
        }
        fn outputs(&self) -> Vec<&'static str> {
            self.outputs.clone()
        }
        fn shards(&self, _: &StageConfig, _: &Inputs) -> Result<Vec<ShardSpec>, StageError> {
            Ok(vec![])
        }
        fn run_shard(&self, _: &ShardCtx<'_>) -> Result<ShardOutcome, StageError> {
            Ok(ShardOutcome::default())
        }
    }

    fn reg(stages: Vec<Fake>) -> Registry {
        let mut r = Registry::new();
        for s in stages {
            r.register(Arc::new(s));
        }
        r
    }

    fn exp(r: &Registry, text: &str, overrides: &[&str]) -> Experiment {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.toml");
        std::fs::write(&path, text).unwrap();
        let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        load_experiment(r, &path, &o).unwrap()
    }

    fn chain() -> Registry {
        reg(vec![
            Fake {
                name: "a",
                inputs: vec![],
                outputs: vec!["a"],
            },
            Fake {
                name: "b",
                inputs: vec!["a"],
                outputs: vec!["b"],
            },
            Fake {
                name: "c",
                inputs: vec![],
                outputs: vec!["c"],
            },
            Fake {
                name: "d",
                inputs: vec!["b", "c"],
                outputs: vec!["d"],
            },
        ])
    }

    #[test]
    fn upstream_change_changes_exactly_the_downstream_keys() {
        let r = chain();
        let p0 = Plan::build(&r, &exp(&r, "[d]\n", &[])).unwrap();
        let p1 = Plan::build(&r, &exp(&r, "[d]\n", &["a.n=2"])).unwrap();
        let names: Vec<&str> = p0.stages.iter().map(|s| s.name()).collect();
        assert_eq!(names, ["a", "b", "c", "d"]);
        let changed: Vec<&str> = p0
            .stages
            .iter()
            .zip(&p1.stages)
            .filter(|(x, y)| x.key != y.key)
            .map(|(x, _)| x.name())
            .collect();
        assert_eq!(changed, ["a", "b", "d"]);
        assert_eq!(p0.downstream_of("b").unwrap(), vec![1, 3]);
    }

    #[test]
    fn keys_are_stable_and_depend_on_every_parameter() {
        let r = chain();
        let k = |o: &[&str]| {
            Plan::build(&r, &exp(&r, "[c]\n", o)).unwrap().stages[0]
                .key
                .clone()
        };
        assert_eq!(k(&[]), k(&[]));
        assert_eq!(k(&[]), k(&["c.n=1"]), "an explicit default is the default");
        assert_ne!(k(&[]), k(&["c.n=3"]));
        assert_eq!(k(&[]).len(), KEY_HEX_LEN);
    }

    #[test]
    fn duplicate_outputs_and_cycles_are_errors() {
        let r = reg(vec![
            Fake {
                name: "a",
                inputs: vec![],
                outputs: vec!["x"],
            },
            Fake {
                name: "b",
                inputs: vec![],
                outputs: vec!["x"],
            },
        ]);
        let e = exp(&r, "[a]\n", &[]);
        assert!(matches!(
            Plan::build(&r, &e),
            Err(PlanError::DuplicateOutput { .. })
        ));
        let r = reg(vec![
            Fake {
                name: "a",
                inputs: vec!["b"],
                outputs: vec!["a"],
            },
            Fake {
                name: "b",
                inputs: vec!["a"],
                outputs: vec!["b"],
            },
        ]);
        let e = exp(&r, "[a]\n", &[]);
        match Plan::build(&r, &e) {
            Err(PlanError::Cycle(c)) => assert_eq!(c, "a → b → a"),
            other => panic!("expected a cycle, got {:?}", other.err()),
        }
    }

    /// A stage "a" whose settings are `n` and `extra`.
    struct Grown(Vec<ParamSpec>);
    impl Stage for Grown {
        fn name(&self) -> &'static str {
            "a"
        }
        fn version(&self) -> u32 {
            1
        }
        fn params(&self) -> Vec<ParamSpec> {
            let mut p = vec![ParamSpec::int("n", 0, 10, 1, "n")];
            p.extend(self.0.iter().cloned());
            p
        }
        fn inputs(&self) -> Vec<&'static str> {
            vec![]
        }
        fn outputs(&self) -> Vec<&'static str> {
            vec!["a"]
        }
        fn shards(&self, _: &StageConfig, _: &Inputs) -> Result<Vec<ShardSpec>, StageError> {
            Ok(vec![])
        }
        fn run_shard(&self, _: &ShardCtx<'_>) -> Result<ShardOutcome, StageError> {
            Ok(ShardOutcome::default())
        }
    }

    /// Claimed: a setting added `unkeyed_at_default` leaves the stage's key as it was before
    /// the setting existed while it holds its default, and changes it at any other value; an
    /// ordinary added setting changes it at its default too.
    #[test]
    fn a_setting_added_unkeyed_at_its_default_keeps_the_earlier_key() {
        let key = |extra: Vec<ParamSpec>, overrides: &[&str]| {
            let mut r = Registry::new();
            r.register(Arc::new(Grown(extra)));
            Plan::build(&r, &exp(&r, "[a]\n", overrides))
                .unwrap()
                .stages[0]
                .key
                .clone()
        };
        let before = key(vec![], &[]);
        let added = || ParamSpec::boolean("new", false, "a new setting").unkeyed_at_default();
        assert_eq!(key(vec![added()], &[]), before);
        assert_eq!(key(vec![added()], &["a.new=false"]), before);
        assert_ne!(key(vec![added()], &["a.new=true"]), before);
        let keyed = ParamSpec::boolean("new", false, "a new setting");
        assert_ne!(key(vec![keyed], &[]), before);
        // The settings keyed as before beside it.
        assert_ne!(key(vec![added()], &["a.n=2"]), before);
    }
}
