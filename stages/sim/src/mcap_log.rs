//! Episodes as MCAP (one file per evaluation shard): JSON messages with JSON Schemas, the way
//! Foxglove reads them (schema encoding `jsonschema`, message encoding `json`, the schema
//! names Foxglove recognises for its own types), zstd-compressed chunks.
//!
//! The episodes of a file follow one another in time: each starts [`GAP_NS`] after the last
//! ended, at the control period's rate, so that a player shows them one after the other.
//!
//! | topic | schema | one message |
//! |---|---|---|
//! | `/episode` | `tampkit.Episode` | at an episode's start: its scene, skeleton, mode, the goal |
//! | `/tf` | `foxglove.FrameTransforms` | per step: world → each arm's link frames and TCP, world → stick |
//! | `/joint_states` | `foxglove.JointStates` | per step: the 14 joint positions (rad) |
//! | `/phase` | `tampkit.Phase` | per step: phase, its action, the skeleton being executed |
//! | `/cost_to_go` | `tampkit.CostToGo` | per step of a learnt controller: Ṽ = E + v̄ of every candidate skeleton |
//! | `/outcome` | `tampkit.Outcome` | at an episode's end: success, final distance, failure |

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use nalgebra::{Rotation3, UnitQuaternion};
use serde_json::{Value, json};
use world::DOF;
use world::kinematics::Pose;

use crate::replay::Outcome;

/// Time between two episodes of a file (ns).
pub const GAP_NS: u64 = 1_000_000_000;

/// The topics of a file, in the order of the table above.
pub const TOPICS: [&str; 6] = [
    "/episode",
    "/tf",
    "/joint_states",
    "/phase",
    "/cost_to_go",
    "/outcome",
];

/// What an episode is, written at its start.
#[derive(Debug, Clone)]
pub struct EpisodeInfo {
    /// `<split>-<scene>-sk<skeleton>` or `<split>-<scene>` for a scene-level episode.
    pub id: String,
    pub split: String,
    pub scene: u32,
    pub mode: String,
    pub variant: String,
    pub disturbance: f64,
    pub goal: [f64; 3],
    pub stick_length_m: f64,
}

/// One state of an episode (after a step; the first is the initial state).
#[derive(Debug, Clone)]
pub struct TraceStep {
    pub q: [f64; DOF],
    pub stick: Pose,
    /// 0-based phase.
    pub phase: usize,
    pub action: &'static str,
    pub skeleton: u32,
    /// The restart this state belongs to (0: the first attempt).
    pub attempt: u32,
    /// (skeleton, its actions, Ṽ) of every candidate at this state; empty open loop.
    pub candidates: Vec<(u32, String, f64)>,
}

#[derive(Debug, thiserror::Error)]
pub enum McapLogError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Mcap {
        path: String,
        source: mcap::McapError,
    },
}

/// An open MCAP file of episodes.
pub struct McapLog {
    w: mcap::Writer<BufWriter<File>>,
    path: String,
    channels: BTreeMap<&'static str, u16>,
    seq: u32,
    /// Where the next episode starts (ns).
    t0_ns: u64,
    dt_ns: u64,
    episodes: u64,
}

fn timestamp(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn time_schema() -> Value {
    json!({
        "type": "object",
        "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
        "required": ["sec", "nsec"]
    })
}

fn vec3_schema() -> Value {
    json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}, "required": ["x", "y", "z"]})
}

/// The JSON Schema of each topic's schema name, Foxglove's fields for its own types.
fn schemas() -> [(&'static str, &'static str, Value); 6] {
    let quat = json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}, "w": {"type": "number"}}, "required": ["x", "y", "z", "w"]});
    let transform = json!({
        "title": "foxglove.FrameTransform",
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": vec3_schema(),
            "rotation": quat,
        },
        "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"]
    });
    let candidate = json!({"type": "object", "properties": {"skeleton": {"type": "integer"}, "actions": {"type": "string"}, "v": {"type": "number"}}, "required": ["skeleton", "actions", "v"]});
    [
        (
            "/episode",
            "tampkit.Episode",
            json!({
                "title": "tampkit.Episode", "type": "object",
                "properties": {
                    "timestamp": time_schema(), "episode": {"type": "string"}, "split": {"type": "string"},
                    "scene": {"type": "integer"}, "mode": {"type": "string"}, "variant": {"type": "string"},
                    "disturbance": {"type": "number"}, "goal": vec3_schema(), "stick_length_m": {"type": "number"}
                },
                "required": ["timestamp", "episode", "split", "scene", "mode", "variant", "disturbance", "goal", "stick_length_m"]
            }),
        ),
        (
            "/tf",
            "foxglove.FrameTransforms",
            json!({
                "title": "foxglove.FrameTransforms", "type": "object",
                "properties": {"transforms": {"type": "array", "items": transform}},
                "required": ["transforms"]
            }),
        ),
        (
            "/joint_states",
            "foxglove.JointStates",
            json!({
                "title": "foxglove.JointStates", "type": "object",
                "properties": {
                    "timestamp": time_schema(),
                    "joints": {"type": "array", "items": {"type": "object", "properties": {"name": {"type": "string"}, "position": {"type": "number"}}, "required": ["name"]}}
                },
                "required": ["timestamp", "joints"]
            }),
        ),
        (
            "/phase",
            "tampkit.Phase",
            json!({
                "title": "tampkit.Phase", "type": "object",
                "properties": {
                    "timestamp": time_schema(), "episode": {"type": "string"}, "attempt": {"type": "integer"},
                    "phase": {"type": "integer"}, "action": {"type": "string"}, "skeleton": {"type": "integer"}
                },
                "required": ["timestamp", "episode", "attempt", "phase", "action", "skeleton"]
            }),
        ),
        (
            "/cost_to_go",
            "tampkit.CostToGo",
            json!({
                "title": "tampkit.CostToGo", "type": "object",
                "properties": {"timestamp": time_schema(), "episode": {"type": "string"}, "candidates": {"type": "array", "items": candidate}},
                "required": ["timestamp", "episode", "candidates"]
            }),
        ),
        (
            "/outcome",
            "tampkit.Outcome",
            json!({
                "title": "tampkit.Outcome", "type": "object",
                "properties": {
                    "timestamp": time_schema(), "episode": {"type": "string"}, "success": {"type": "boolean"},
                    "final_distance_m": {"type": ["number", "null"]}, "phases_completed": {"type": "integer"},
                    "steps": {"type": "integer"}, "failure": {"type": "string"}
                },
                "required": ["timestamp", "episode", "success", "final_distance_m", "phases_completed", "steps", "failure"]
            }),
        ),
    ]
}

fn transform(ns: u64, child: String, p: &Pose) -> Value {
    let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(p.rot));
    json!({
        "timestamp": timestamp(ns),
        "parent_frame_id": "world",
        "child_frame_id": child,
        "translation": {"x": p.pos.x, "y": p.pos.y, "z": p.pos.z},
        "rotation": {"x": r.i, "y": r.j, "z": r.k, "w": r.w},
    })
}

/// The joint names of q, in its order.
pub fn joint_names() -> [String; DOF] {
    std::array::from_fn(|j| {
        let arm = if j < 7 { "left" } else { "right" };
        format!("{arm}_joint{}", j % 7 + 1)
    })
}

impl McapLog {
    /// A new file at `path`; `dt` is the control period (s).
    pub fn create(path: &Path, dt: f64) -> Result<Self, McapLogError> {
        let p = path.display().to_string();
        let f = File::create(path).map_err(|source| McapLogError::Io {
            path: p.clone(),
            source,
        })?;
        let mcap_err = |source| McapLogError::Mcap {
            path: p.clone(),
            source,
        };
        // One compression thread: the same episodes give the same bytes.
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .profile("")
            .create(BufWriter::new(f))
            .map_err(mcap_err)?;
        let mut channels = BTreeMap::new();
        for (topic, name, schema) in schemas() {
            let data = serde_json::to_vec(&schema).expect("a JSON value");
            let sid = w.add_schema(name, "jsonschema", &data).map_err(mcap_err)?;
            let cid = w
                .add_channel(sid, topic, "json", &BTreeMap::new())
                .map_err(mcap_err)?;
            channels.insert(topic, cid);
        }
        Ok(Self {
            w,
            path: p,
            channels,
            seq: 0,
            t0_ns: 0,
            dt_ns: (dt * 1e9).round() as u64,
            episodes: 0,
        })
    }

    fn write(&mut self, topic: &str, ns: u64, msg: &Value) -> Result<(), McapLogError> {
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[topic],
            sequence: self.seq,
            log_time: ns,
            publish_time: ns,
        };
        self.seq += 1;
        let data = serde_json::to_vec(msg).expect("a JSON value");
        self.w
            .write_to_known_channel(&header, &data)
            .map_err(|source| McapLogError::Mcap {
                path: self.path.clone(),
                source,
            })
    }

    /// One whole episode: its start, every state of `trace`, its outcome.
    pub fn episode(
        &mut self,
        info: &EpisodeInfo,
        trace: &[TraceStep],
        outcome: &Outcome,
    ) -> Result<(), McapLogError> {
        let t0 = self.t0_ns;
        let id = info.id.as_str();
        self.write(
            "/episode",
            t0,
            &json!({
                "timestamp": timestamp(t0), "episode": id, "split": info.split, "scene": info.scene,
                "mode": info.mode, "variant": info.variant, "disturbance": info.disturbance,
                "goal": {"x": info.goal[0], "y": info.goal[1], "z": info.goal[2]},
                "stick_length_m": info.stick_length_m,
            }),
        )?;
        let names = joint_names();
        for (i, s) in trace.iter().enumerate() {
            let ns = t0 + i as u64 * self.dt_ns;
            let robot = world::fk(&s.q);
            let mut tfs = Vec::with_capacity(17);
            for (arm, a) in ["left", "right"].iter().zip(&robot.arms) {
                for (k, f) in a.frames.iter().enumerate() {
                    let child = if k == 7 {
                        format!("{arm}_tcp")
                    } else {
                        format!("{arm}_link{}", k + 1)
                    };
                    tfs.push(transform(ns, child, f));
                }
            }
            tfs.push(transform(ns, "stick".into(), &s.stick));
            self.write("/tf", ns, &json!({ "transforms": tfs }))?;
            let joints: Vec<Value> = names
                .iter()
                .zip(&s.q)
                .map(|(n, q)| json!({"name": n, "position": q}))
                .collect();
            self.write(
                "/joint_states",
                ns,
                &json!({"timestamp": timestamp(ns), "joints": joints}),
            )?;
            self.write(
                "/phase",
                ns,
                &json!({
                    "timestamp": timestamp(ns), "episode": id, "attempt": s.attempt,
                    "phase": s.phase + 1, "action": s.action, "skeleton": s.skeleton,
                }),
            )?;
            if !s.candidates.is_empty() {
                let c: Vec<Value> = s
                    .candidates
                    .iter()
                    .map(|(k, a, v)| json!({"skeleton": k, "actions": a, "v": v}))
                    .collect();
                self.write(
                    "/cost_to_go",
                    ns,
                    &json!({"timestamp": timestamp(ns), "episode": id, "candidates": c}),
                )?;
            }
        }
        let end = t0 + trace.len().saturating_sub(1) as u64 * self.dt_ns;
        let d = outcome.final_distance_m;
        self.write(
            "/outcome",
            end,
            &json!({
                "timestamp": timestamp(end), "episode": id, "success": outcome.success,
                "final_distance_m": if d.is_finite() { json!(d) } else { Value::Null },
                "phases_completed": outcome.phases_completed, "steps": outcome.steps,
                "failure": outcome.failure,
            }),
        )?;
        self.t0_ns = end + GAP_NS;
        self.episodes += 1;
        Ok(())
    }

    /// Writes the summary and closes the file; the number of episodes and messages written.
    pub fn finish(mut self) -> Result<(u64, u64), McapLogError> {
        let path = self.path.clone();
        self.w
            .finish()
            .map_err(|source| McapLogError::Mcap { path, source })?;
        Ok((self.episodes, u64::from(self.seq)))
    }
}
