//! Experiment files: TOML read into a validated, canonical configuration.
//!
//! Each stage declares its section as a list of [`ParamSpec`]s (key, kind with its allowed
//! values, default, doc). A file is parsed with spans kept, every key of every section is
//! checked against its spec, `--set section.key=value` overrides go through the same check,
//! and defaults fill what the file leaves out. The result, [`Experiment`], holds one sorted
//! map per section; its canonical JSON is what cache keys hash.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// A configuration value, after validation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Value {
    Bool(bool),
    Int(i64),
    Float(f64),
    Range([f64; 2]),
    Str(String),
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Bool(b) => write!(f, "{b}"),
            Value::Int(i) => write!(f, "{i}"),
            Value::Float(x) => write!(f, "{x}"),
            Value::Range([a, b]) => write!(f, "[{a}, {b}]"),
            Value::Str(s) => write!(f, "{s:?}"),
        }
    }
}

/// What a parameter accepts.
#[derive(Debug, Clone)]
pub enum ParamKind {
    Bool,
    Int {
        min: i64,
        max: i64,
    },
    Float {
        min: f64,
        max: f64,
    },
    /// `[lo, hi]` with `min ≤ lo ≤ hi ≤ max`: a sampling box edge.
    Range {
        min: f64,
        max: f64,
    },
    Choice(&'static [&'static str]),
    Str,
}

impl ParamKind {
    fn type_name(&self) -> &'static str {
        match self {
            ParamKind::Bool => "a boolean",
            ParamKind::Int { .. } => "an integer",
            ParamKind::Float { .. } => "a number",
            ParamKind::Range { .. } => "a pair of numbers [lo, hi]",
            ParamKind::Choice(_) | ParamKind::Str => "a string",
        }
    }

    /// The allowed values, in words.
    pub fn allowed(&self, key: &str) -> String {
        match self {
            ParamKind::Bool => "true or false".into(),
            ParamKind::Int { min, max } => format!("an integer with {min} ≤ {key} ≤ {max}"),
            ParamKind::Float { min, max } => format!("a number with {min} ≤ {key} ≤ {max}"),
            ParamKind::Range { min, max } => format!("[lo, hi] with {min} ≤ lo ≤ hi ≤ {max}"),
            ParamKind::Choice(c) => format!(
                "one of {}",
                c.iter()
                    .map(|s| format!("{s:?}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            ParamKind::Str => "any string".into(),
        }
    }
}

/// One key of a stage's config section.
#[derive(Debug, Clone)]
pub struct ParamSpec {
    pub key: &'static str,
    pub kind: ParamKind,
    pub default: Value,
    pub doc: &'static str,
    /// Whether the setting is part of the stage's cache key at its default value
    /// ([`ParamSpec::unkeyed_at_default`]); at any other value it always is.
    pub keyed_at_default: bool,
}

impl ParamSpec {
    pub fn int(key: &'static str, min: i64, max: i64, default: i64, doc: &'static str) -> Self {
        Self {
            key,
            kind: ParamKind::Int { min, max },
            default: Value::Int(default),
            doc,
            keyed_at_default: true,
        }
    }
    pub fn float(key: &'static str, min: f64, max: f64, default: f64, doc: &'static str) -> Self {
        Self {
            key,
            kind: ParamKind::Float { min, max },
            default: Value::Float(default),
            doc,
            keyed_at_default: true,
        }
    }
    pub fn range(
        key: &'static str,
        min: f64,
        max: f64,
        default: [f64; 2],
        doc: &'static str,
    ) -> Self {
        Self {
            key,
            kind: ParamKind::Range { min, max },
            default: Value::Range(default),
            doc,
            keyed_at_default: true,
        }
    }
    pub fn choice(
        key: &'static str,
        choices: &'static [&'static str],
        default: &'static str,
        doc: &'static str,
    ) -> Self {
        Self {
            key,
            kind: ParamKind::Choice(choices),
            default: Value::Str(default.into()),
            doc,
            keyed_at_default: true,
        }
    }
    pub fn string(key: &'static str, default: &str, doc: &'static str) -> Self {
        Self {
            key,
            kind: ParamKind::Str,
            default: Value::Str(default.into()),
            doc,
            keyed_at_default: true,
        }
    }
    /// A setting added to a stage whose artifacts already fill stores, whose default does
    /// what the stage did before it existed: left out of the cache key while it holds its
    /// default, so that adding it keeps every earlier key, and the artifacts under them,
    /// valid. Any other value is keyed as every setting is.
    pub fn unkeyed_at_default(mut self) -> Self {
        self.keyed_at_default = false;
        self
    }

    /// Whether `value` of this setting goes into the cache key.
    pub fn keyed(&self, value: &Value) -> bool {
        self.keyed_at_default || *value != self.default
    }

    pub fn boolean(key: &'static str, default: bool, doc: &'static str) -> Self {
        Self {
            key,
            kind: ParamKind::Bool,
            default: Value::Bool(default),
            doc,
            keyed_at_default: true,
        }
    }
}

/// A raw value as it appears in the file or on the command line, before checking.
#[derive(Debug, Clone)]
enum Raw {
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Array(Vec<Raw>),
    Other(&'static str),
}

impl Raw {
    fn describe(&self) -> String {
        match self {
            Raw::Bool(b) => format!("boolean {b}"),
            Raw::Int(i) => format!("integer {i}"),
            Raw::Float(x) => format!("number {x}"),
            Raw::Str(s) => format!("string {s:?}"),
            Raw::Array(a) => format!("array of {} items", a.len()),
            Raw::Other(what) => what.to_string(),
        }
    }

    fn from_toml(v: &toml_edit::Value) -> Raw {
        use toml_edit::Value as V;
        match v {
            V::Boolean(b) => Raw::Bool(*b.value()),
            V::Integer(i) => Raw::Int(*i.value()),
            V::Float(f) => Raw::Float(*f.value()),
            V::String(s) => Raw::Str(s.value().clone()),
            V::Array(a) => Raw::Array(a.iter().map(Raw::from_toml).collect()),
            V::Datetime(_) => Raw::Other("a date-time"),
            V::InlineTable(_) => Raw::Other("a table"),
        }
    }
}

/// Where a value came from, for error messages.
#[derive(Debug, Clone, PartialEq)]
pub enum Origin {
    File { path: PathBuf, line: usize },
    Override(String),
    Default,
}

impl fmt::Display for Origin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Origin::File { path, line } => write!(f, "{}:{line}", path.display()),
            Origin::Override(s) => write!(f, "--set {s}"),
            Origin::Default => write!(f, "default"),
        }
    }
}

/// A bad experiment file or override. Every variant names where.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("experiment file {path}: {message}")]
    File { path: PathBuf, message: String },
    #[error("{origin}: {message}")]
    Syntax { origin: Origin, message: String },
    #[error("{origin}: unknown section [{section}]; allowed sections: {allowed}")]
    UnknownSection {
        origin: Origin,
        section: String,
        allowed: String,
    },
    #[error("{origin}: unknown key `{section}.{key}`; allowed keys in [{section}]: {allowed}")]
    UnknownKey {
        origin: Origin,
        section: String,
        key: String,
        allowed: String,
    },
    #[error("{origin}: `{section}.{key}` must be {expected}, found {found}; allowed: {allowed}")]
    WrongType {
        origin: Origin,
        section: String,
        key: String,
        expected: &'static str,
        found: String,
        allowed: String,
    },
    #[error("{origin}: `{section}.{key}` = {found} is out of range; allowed: {allowed}")]
    OutOfRange {
        origin: Origin,
        section: String,
        key: String,
        found: String,
        allowed: String,
    },
    #[error("{origin}: {message}")]
    Invalid { origin: Origin, message: String },
}

/// One section's declared parameters.
pub struct SectionSpec<'a> {
    pub name: &'a str,
    pub params: &'a [ParamSpec],
}

/// The `[experiment]` section every file has.
pub fn experiment_params() -> Vec<ParamSpec> {
    vec![
        ParamSpec::string("name", "", "a short name; defaults to the file stem"),
        ParamSpec::string("description", "", "free text"),
        ParamSpec::int(
            "seed",
            0,
            (1 << 53) - 1,
            0,
            "experiment seed; stage seeds derive from it",
        ),
    ]
}

/// A validated experiment: every section of every stage, with defaults filled in.
#[derive(Debug, Clone)]
pub struct Experiment {
    pub path: PathBuf,
    /// BLAKE3 of the file's bytes.
    pub file_hash: String,
    pub overrides: Vec<String>,
    pub sections: BTreeMap<String, BTreeMap<String, Value>>,
    /// Sections the file itself names (besides `[experiment]`): the stages the user asked for.
    pub named_sections: Vec<String>,
    /// Where each `section.key` was set (file line or override), for messages.
    pub origins: BTreeMap<String, Origin>,
    /// The `[sweep]` axes, in the order the file (then `--set sweep.…`) gives them.
    pub sweep: Vec<SweepAxis>,
}

/// The section of an experiment file that lists the values of swept settings:
/// `[sweep]` with `train.variant = ["full", "mse"]` (or `[sweep.train]` with
/// `variant = [...]`), expanded into one experiment per point of the grid.
pub const SWEEP: &str = "sweep";

/// One axis of a sweep: `section.key` over `values`, each checked like the setting itself.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepAxis {
    pub section: String,
    pub key: String,
    pub values: Vec<Value>,
    pub origin: Origin,
}

impl SweepAxis {
    /// `section.key=value` of the axis at `value`, as an override.
    pub fn override_at(&self, i: usize) -> String {
        format!("{}.{}={}", self.section, self.key, self.values[i])
    }
}

impl Experiment {
    /// Reads, parses and validates an experiment file and its overrides against `specs`.
    pub fn load(
        path: &Path,
        overrides: &[String],
        specs: &[SectionSpec<'_>],
    ) -> Result<Self, ConfigError> {
        let bytes = std::fs::read(path).map_err(|e| ConfigError::File {
            path: path.to_path_buf(),
            message: if e.kind() == std::io::ErrorKind::NotFound {
                "not found".into()
            } else {
                e.to_string()
            },
        })?;
        let text = String::from_utf8(bytes.clone()).map_err(|_| ConfigError::File {
            path: path.to_path_buf(),
            message: "not valid UTF-8".into(),
        })?;
        let file_hash = blake3::hash(&bytes).to_hex().to_string();
        let mut exp = Self::parse(path, &text, specs)?;
        exp.file_hash = file_hash;
        for o in overrides {
            exp.apply_override(o, specs)?;
        }
        exp.overrides = overrides.to_vec();
        if exp.get_str("experiment", "name").is_some_and(str::is_empty) {
            let stem = path
                .file_stem()
                .map(|s| s.to_string_lossy().to_string())
                .unwrap_or_default();
            exp.set("experiment", "name", Value::Str(stem));
        }
        Ok(exp)
    }

    fn parse(path: &Path, text: &str, specs: &[SectionSpec<'_>]) -> Result<Self, ConfigError> {
        let line_of = |offset: usize| {
            text[..offset.min(text.len())]
                .bytes()
                .filter(|b| *b == b'\n')
                .count()
                + 1
        };
        let origin_at = |span: Option<std::ops::Range<usize>>| Origin::File {
            path: path.to_path_buf(),
            line: span.map(|s| line_of(s.start)).unwrap_or(1),
        };
        let doc =
            toml_edit::Document::parse(text.to_string()).map_err(|e| ConfigError::Syntax {
                origin: origin_at(e.span()),
                message: e.message().trim().to_string(),
            })?;
        let mut exp = Self::defaults(path, specs);
        for (section, item) in doc.as_table().iter() {
            let key_span = doc.as_table().key(section).and_then(|k| k.span());
            if section == SWEEP {
                exp.sweep = parse_sweep(item, specs, &origin_at, key_span)?;
                continue;
            }
            let Some(spec) = specs.iter().find(|s| s.name == section) else {
                return Err(ConfigError::UnknownSection {
                    origin: origin_at(key_span),
                    section: section.into(),
                    allowed: specs.iter().map(|s| s.name).collect::<Vec<_>>().join(", "),
                });
            };
            let Some(table) = item.as_table_like() else {
                return Err(ConfigError::Invalid {
                    origin: origin_at(key_span),
                    message: format!("`{section}` must be a table ([{section}])"),
                });
            };
            if section != "experiment" {
                exp.named_sections.push(section.to_string());
            }
            for (key, value) in table.iter() {
                let span = table
                    .key(key)
                    .and_then(|k| k.span())
                    .or_else(|| value.span());
                let origin = origin_at(span);
                let raw = match value {
                    toml_edit::Item::Value(v) => Raw::from_toml(v),
                    toml_edit::Item::Table(_) | toml_edit::Item::ArrayOfTables(_) => {
                        Raw::Other("a table")
                    }
                    toml_edit::Item::None => continue,
                };
                let v = check(spec, key, &raw, &origin)?;
                exp.origins.insert(format!("{section}.{key}"), origin);
                exp.set(section, key, v);
            }
        }
        Ok(exp)
    }

    fn defaults(path: &Path, specs: &[SectionSpec<'_>]) -> Self {
        let sections = specs
            .iter()
            .map(|s| {
                (
                    s.name.to_string(),
                    s.params
                        .iter()
                        .map(|p| (p.key.to_string(), p.default.clone()))
                        .collect(),
                )
            })
            .collect();
        Self {
            path: path.to_path_buf(),
            file_hash: String::new(),
            overrides: Vec::new(),
            sections,
            named_sections: Vec::new(),
            origins: BTreeMap::new(),
            sweep: Vec::new(),
        }
    }

    /// The grid of the sweep: one list of overrides per point, the first axis varying
    /// slowest; one empty point without a sweep.
    pub fn sweep_points(&self) -> Vec<Vec<String>> {
        let mut points: Vec<Vec<String>> = vec![Vec::new()];
        for axis in &self.sweep {
            points = points
                .into_iter()
                .flat_map(|p| {
                    (0..axis.values.len()).map(move |i| {
                        let mut q = p.clone();
                        q.push(axis.override_at(i));
                        q
                    })
                })
                .collect();
        }
        points
    }

    /// Applies one `section.key=value` override; the value is TOML (`3`, `0.5`, `[0, 1]`,
    /// `"x"`), and a bare word is taken as a string.
    pub fn apply_override(
        &mut self,
        text: &str,
        specs: &[SectionSpec<'_>],
    ) -> Result<(), ConfigError> {
        let origin = Origin::Override(text.to_string());
        let bad = |message: String| ConfigError::Invalid {
            origin: origin.clone(),
            message,
        };
        let (path, value) = text
            .split_once('=')
            .ok_or_else(|| bad("expected section.key=value".into()))?;
        let (section, key) = path
            .trim()
            .split_once('.')
            .ok_or_else(|| bad(format!("`{path}` must be section.key")))?;
        if section == SWEEP {
            let (sec, k) = key
                .split_once('.')
                .ok_or_else(|| bad(format!("`{path}` must be sweep.section.key")))?;
            let raw = match format!("v = {}", value.trim()).parse::<toml_edit::DocumentMut>() {
                Ok(doc) => doc.get("v").and_then(|i| i.as_value()).map(Raw::from_toml),
                Err(_) => None,
            };
            let raw = raw.ok_or_else(|| bad(format!("`{path}` takes a TOML array of values")))?;
            let axis = sweep_axis(specs, sec, k, &raw, &origin)?;
            match self
                .sweep
                .iter_mut()
                .find(|a| a.section == axis.section && a.key == axis.key)
            {
                Some(a) => *a = axis,
                None => self.sweep.push(axis),
            }
            return Ok(());
        }
        let Some(spec) = specs.iter().find(|s| s.name == section) else {
            return Err(ConfigError::UnknownSection {
                origin,
                section: section.into(),
                allowed: specs.iter().map(|s| s.name).collect::<Vec<_>>().join(", "),
            });
        };
        let value = value.trim();
        let raw = match format!("v = {value}").parse::<toml_edit::DocumentMut>() {
            Ok(doc) => match doc.get("v").and_then(|i| i.as_value()) {
                Some(v) => Raw::from_toml(v),
                None => Raw::Str(value.to_string()),
            },
            Err(_) => Raw::Str(value.to_string()),
        };
        let v = check(spec, key, &raw, &origin)?;
        self.origins.insert(format!("{section}.{key}"), origin);
        self.set(section, key, v);
        // A setting fixed on the command line is no longer swept.
        self.sweep
            .retain(|a| !(a.section == section && a.key == key));
        if section != "experiment" && !self.named_sections.iter().any(|s| s == section) {
            self.named_sections.push(section.to_string());
        }
        Ok(())
    }

    fn set(&mut self, section: &str, key: &str, v: Value) {
        self.sections
            .entry(section.to_string())
            .or_default()
            .insert(key.to_string(), v);
    }

    pub fn section(&self, name: &str) -> Option<&BTreeMap<String, Value>> {
        self.sections.get(name)
    }

    pub fn get_str(&self, section: &str, key: &str) -> Option<&str> {
        match self.sections.get(section)?.get(key)? {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }

    pub fn name(&self) -> &str {
        self.get_str("experiment", "name").unwrap_or("")
    }

    pub fn seed(&self) -> u64 {
        match self.sections.get("experiment").and_then(|s| s.get("seed")) {
            Some(Value::Int(i)) => *i as u64,
            _ => 0,
        }
    }
}

/// Checks one raw value against its section's spec.
/// The `[sweep]` table: `section.key = [values]`, as dotted keys or sub-tables.
fn parse_sweep(
    item: &toml_edit::Item,
    specs: &[SectionSpec<'_>],
    origin_at: &dyn Fn(Option<std::ops::Range<usize>>) -> Origin,
    span: Option<std::ops::Range<usize>>,
) -> Result<Vec<SweepAxis>, ConfigError> {
    let invalid = |origin: Origin, message: String| ConfigError::Invalid { origin, message };
    let table = item.as_table_like().ok_or_else(|| {
        invalid(
            origin_at(span.clone()),
            "`sweep` must be a table ([sweep], with section.key = [values])".into(),
        )
    })?;
    let mut out = Vec::new();
    for (section, sub) in table.iter() {
        let sec_span = table
            .key(section)
            .and_then(|k| k.span())
            .or_else(|| span.clone());
        let sub = sub.as_table_like().ok_or_else(|| {
            invalid(
                origin_at(sec_span.clone()),
                format!("sweep axis `{section}` must be section.key = [values]"),
            )
        })?;
        for (key, value) in sub.iter() {
            let origin = origin_at(
                sub.key(key)
                    .and_then(|k| k.span())
                    .or_else(|| sec_span.clone()),
            );
            let raw = match value {
                toml_edit::Item::Value(v) => Raw::from_toml(v),
                _ => Raw::Other("a table"),
            };
            out.push(sweep_axis(specs, section, key, &raw, &origin)?);
        }
    }
    Ok(out)
}

/// One axis: `raw` must be a non-empty array whose every item the setting accepts.
fn sweep_axis(
    specs: &[SectionSpec<'_>],
    section: &str,
    key: &str,
    raw: &Raw,
    origin: &Origin,
) -> Result<SweepAxis, ConfigError> {
    let Some(spec) = specs.iter().find(|s| s.name == section) else {
        return Err(ConfigError::UnknownSection {
            origin: origin.clone(),
            section: section.into(),
            allowed: specs.iter().map(|s| s.name).collect::<Vec<_>>().join(", "),
        });
    };
    let Raw::Array(items) = raw else {
        return Err(ConfigError::Invalid {
            origin: origin.clone(),
            message: format!(
                "sweep axis `{section}.{key}` must be an array of values, found {}",
                raw.describe()
            ),
        });
    };
    if items.is_empty() {
        return Err(ConfigError::Invalid {
            origin: origin.clone(),
            message: format!("sweep axis `{section}.{key}` has no values"),
        });
    }
    let values = items
        .iter()
        .map(|r| check(spec, key, r, origin))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(SweepAxis {
        section: section.into(),
        key: key.into(),
        values,
        origin: origin.clone(),
    })
}

fn check(
    spec: &SectionSpec<'_>,
    key: &str,
    raw: &Raw,
    origin: &Origin,
) -> Result<Value, ConfigError> {
    let section = spec.name;
    let Some(p) = spec.params.iter().find(|p| p.key == key) else {
        return Err(ConfigError::UnknownKey {
            origin: origin.clone(),
            section: section.into(),
            key: key.into(),
            allowed: spec
                .params
                .iter()
                .map(|p| p.key)
                .collect::<Vec<_>>()
                .join(", "),
        });
    };
    let allowed = p.kind.allowed(key);
    let wrong_type = || ConfigError::WrongType {
        origin: origin.clone(),
        section: section.into(),
        key: key.into(),
        expected: p.kind.type_name(),
        found: raw.describe(),
        allowed: allowed.clone(),
    };
    let out_of_range = |found: String| ConfigError::OutOfRange {
        origin: origin.clone(),
        section: section.into(),
        key: key.into(),
        found,
        allowed: allowed.clone(),
    };
    let as_f64 = |r: &Raw| match r {
        Raw::Int(i) => Some(*i as f64),
        Raw::Float(x) => Some(*x),
        _ => None,
    };
    match (&p.kind, raw) {
        (ParamKind::Bool, Raw::Bool(b)) => Ok(Value::Bool(*b)),
        (ParamKind::Int { min, max }, Raw::Int(i)) => {
            if i < min || i > max {
                Err(out_of_range(i.to_string()))
            } else {
                Ok(Value::Int(*i))
            }
        }
        (ParamKind::Float { min, max }, r @ (Raw::Int(_) | Raw::Float(_))) => {
            let x = as_f64(r).unwrap_or(f64::NAN);
            if !x.is_finite() || x < *min || x > *max {
                Err(out_of_range(x.to_string()))
            } else {
                Ok(Value::Float(x))
            }
        }
        (ParamKind::Range { min, max }, Raw::Array(items)) => {
            let xs: Option<Vec<f64>> = items.iter().map(as_f64).collect();
            match xs.as_deref() {
                Some([lo, hi]) => {
                    let ok = lo.is_finite() && hi.is_finite() && lo <= hi && lo >= min && hi <= max;
                    if ok {
                        Ok(Value::Range([*lo, *hi]))
                    } else {
                        Err(out_of_range(format!("[{lo}, {hi}]")))
                    }
                }
                _ => Err(wrong_type()),
            }
        }
        (ParamKind::Choice(choices), Raw::Str(s)) => {
            if choices.contains(&s.as_str()) {
                Ok(Value::Str(s.clone()))
            } else {
                Err(out_of_range(format!("{s:?}")))
            }
        }
        (ParamKind::Str, Raw::Str(s)) => Ok(Value::Str(s.clone())),
        _ => Err(wrong_type()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn specs() -> Vec<ParamSpec> {
        vec![
            ParamSpec::int("train", 0, 100, 10, "n"),
            ParamSpec::range("goal_x", -1.0, 1.0, [-0.5, 0.5], "box"),
            ParamSpec::choice("device", &["cpu", "cuda"], "cpu", "d"),
        ]
    }

    fn load(text: &str, overrides: &[&str]) -> Result<Experiment, ConfigError> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("e.toml");
        std::fs::write(&path, text).unwrap();
        let exp = experiment_params();
        let st = specs();
        let sp = [
            SectionSpec {
                name: "experiment",
                params: &exp,
            },
            SectionSpec {
                name: "scenes",
                params: &st,
            },
        ];
        let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        Experiment::load(&path, &o, &sp)
    }

    #[test]
    fn defaults_fill_and_name_comes_from_stem() {
        let e = load("[scenes]\ntrain = 3\n", &[]).unwrap();
        assert_eq!(e.sections["scenes"]["train"], Value::Int(3));
        assert_eq!(e.sections["scenes"]["goal_x"], Value::Range([-0.5, 0.5]));
        assert_eq!(e.name(), "e");
        assert_eq!(e.named_sections, vec!["scenes".to_string()]);
    }

    #[test]
    fn errors_name_line_key_and_allowed_values() {
        let msg = load("[scenes]\n\ntrian = 3\n", &[])
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("e.toml:3")
                && msg.contains("scenes.trian")
                && msg.contains("train, goal_x, device"),
            "{msg}"
        );
        let msg = load("[scenes]\ntrain = \"many\"\n", &[])
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains(":2")
                && msg.contains("must be an integer")
                && msg.contains("0 ≤ train ≤ 100"),
            "{msg}"
        );
        let msg = load("[scenes]\ngoal_x = [0.9, 0.1]\n", &[])
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("out of range") && msg.contains("lo ≤ hi"),
            "{msg}"
        );
        let msg = load("[scenes]\ndevice = \"tpu\"\n", &[])
            .unwrap_err()
            .to_string();
        assert!(msg.contains("\"cpu\", \"cuda\""), "{msg}");
        let msg = load("[scens]\n", &[]).unwrap_err().to_string();
        assert!(
            msg.contains("unknown section [scens]") && msg.contains("experiment, scenes"),
            "{msg}"
        );
        let msg = load("[scenes\n", &[]).unwrap_err().to_string();
        assert!(msg.contains("e.toml:1"), "{msg}");
    }

    #[test]
    fn overrides_are_validated_the_same_way() {
        let e = load(
            "[scenes]\ntrain = 3\n",
            &["scenes.train=7", "scenes.device=cuda"],
        )
        .unwrap();
        assert_eq!(e.sections["scenes"]["train"], Value::Int(7));
        assert_eq!(e.sections["scenes"]["device"], Value::Str("cuda".into()));
        let msg = load("", &["scenes.train=700"]).unwrap_err().to_string();
        assert!(
            msg.contains("--set scenes.train=700") && msg.contains("out of range"),
            "{msg}"
        );
        let msg = load("", &["scenes.nope=1"]).unwrap_err().to_string();
        assert!(msg.contains("unknown key `scenes.nope`"), "{msg}");
    }

    /// Claimed (issue 16): `[sweep]` axes, as dotted keys or sub-tables, expand into their
    /// grid with the first axis slowest, each value checked like the setting (a bad one named
    /// with its file line); `--set sweep.…` replaces or adds an axis, and a plain `--set` of a
    /// swept key fixes it.
    #[test]
    fn sweeps_expand_into_checked_points_and_overrides_reach_their_axes() {
        let text = "[scenes]\ntrain = 3\n\n[sweep]\nscenes.train = [1, 2]\nscenes.device = [\"cpu\", \"cuda\"]\n\n[sweep.experiment]\nseed = [4]\n";
        let e = load(text, &[]).unwrap();
        let want: Vec<Vec<&str>> = vec![
            vec![
                "scenes.train=1",
                "scenes.device=\"cpu\"",
                "experiment.seed=4",
            ],
            vec![
                "scenes.train=1",
                "scenes.device=\"cuda\"",
                "experiment.seed=4",
            ],
            vec![
                "scenes.train=2",
                "scenes.device=\"cpu\"",
                "experiment.seed=4",
            ],
            vec![
                "scenes.train=2",
                "scenes.device=\"cuda\"",
                "experiment.seed=4",
            ],
        ];
        let want: Vec<Vec<String>> = want
            .into_iter()
            .map(|p| p.into_iter().map(String::from).collect())
            .collect();
        assert_eq!(e.sweep_points(), want);
        // Each point is an ordinary experiment with its overrides.
        let p = load(text, &["scenes.train=2", "scenes.device=\"cuda\""]).unwrap();
        assert_eq!(p.sections["scenes"]["train"], Value::Int(2));
        assert_eq!(p.sections["scenes"]["device"], Value::Str("cuda".into()));
        let e = load(text, &["sweep.scenes.train=[5, 6, 7]"]).unwrap();
        assert_eq!(e.sweep_points().len(), 6);
        let e = load(text, &["scenes.train=9"]).unwrap();
        assert_eq!(e.sweep_points().len(), 2);
        assert_eq!(e.sections["scenes"]["train"], Value::Int(9));
        assert_eq!(
            load("", &[]).unwrap().sweep_points(),
            vec![Vec::<String>::new()]
        );
        let msg = load("[sweep]\nscenes.train = [1, 700]\n", &[])
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("e.toml:2") && msg.contains("out of range"),
            "{msg}"
        );
        let msg = load("[sweep]\n\nscenes.trian = [1]\n", &[])
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("e.toml:3") && msg.contains("unknown key `scenes.trian`"),
            "{msg}"
        );
        let msg = load("[sweep]\nscenes.train = 4\n", &[])
            .unwrap_err()
            .to_string();
        assert!(msg.contains("must be an array"), "{msg}");
        let msg = load("[sweep]\nscens.train = [4]\n", &[])
            .unwrap_err()
            .to_string();
        assert!(msg.contains("unknown section [scens]"), "{msg}");
        let msg = load("", &["sweep.scenes.device=[\"tpu\"]"])
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("--set sweep.scenes.device") && msg.contains("\"cpu\", \"cuda\""),
            "{msg}"
        );
        let msg = load("", &["sweep.scenes.train=[]"])
            .unwrap_err()
            .to_string();
        assert!(msg.contains("has no values"), "{msg}");
    }
}
