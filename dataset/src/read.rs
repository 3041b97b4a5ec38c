//! Reading one shard: its scenes (images), its solutions (labels) and, with an `mpc` artifact,
//! its rollouts and transitions, joined into examples.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::Arc;

use arrow::array::{Array, BooleanArray, Float64Array, ListArray, StringArray, UInt32Array};
use pipeline::store::{Artifact, table_file_name};
use schemas::RecordBatch;
use schemas::scenes::SceneImages;
use schemas::skeletons::ActionId;
use schemas::transitions::{self as tt, RowKind, sym_index};

use crate::{
    BLOCK, CHANNELS, DOF, DatasetError, Example, Reader, Result, SCENE_GEOMETRY, SkeletonInfo,
    Trajectory, artifact_err, flags,
};

/// Rows per record batch read.
const BATCH_ROWS: usize = 8192;

/// The verified path of shard `shard`'s file of `table`.
fn shard_file(a: &Artifact, table: &str, shard: &str) -> Result<PathBuf> {
    let name = table_file_name(table, shard);
    let f = a
        .manifest
        .files
        .iter()
        .find(|f| f.name == name)
        .ok_or_else(|| artifact_err(a, format!("no file `{name}`")))?;
    Ok(a.verify_file(f)?)
}

/// The skeletons by id, with their actions' stable ids checked against their names.
pub(crate) fn skeletons(a: &Artifact) -> Result<BTreeMap<u32, SkeletonInfo>> {
    let def = schemas::skeletons::schema();
    let mut out = BTreeMap::new();
    for f in a.table_files(schemas::skeletons::NAME) {
        let path = a.verify_file(f)?;
        for b in schemas::read_batches(&path, &def)? {
            for row in schemas::skeletons::from_batch(&b)? {
                let actions = row
                    .action_ids
                    .iter()
                    .zip(&row.actions)
                    .map(|(&id, name)| match ActionId::from_id(id) {
                        Some(a) if a.name() == name => Ok(a),
                        _ => Err(artifact_err(
                            a,
                            format!(
                                "{}: skeleton {}: action `{name}` has id {id}, which is not its stable id (schemas::skeletons::ActionId)",
                                path.display(),
                                row.skeleton
                            ),
                        )),
                    })
                    .collect::<Result<Vec<_>>>()?;
                out.insert(
                    row.skeleton,
                    SkeletonInfo {
                        skeleton: row.skeleton,
                        actions,
                    },
                );
            }
        }
    }
    Ok(out)
}

/// The action-object image of `action` in a scene: depth, then the masks of
/// [`crate::image_objects`].
pub(crate) fn action_image(images: &SceneImages, action: ActionId, grasp_end1: bool) -> Arc<[f32]> {
    let n = images.depth_m.len();
    let mut v = vec![0.0f32; CHANNELS * n];
    v[..n].copy_from_slice(&images.depth_m);
    for (c, object) in crate::image_objects(action, grasp_end1).iter().enumerate() {
        for (dst, &m) in v[(1 + c) * n..(2 + c) * n]
            .iter_mut()
            .zip(images.mask(*object))
        {
            *dst = f32::from(m);
        }
    }
    v.into()
}

/// [`crate::Example::geometry`] of a scene: the goal; the stick's centre and its half axis at
/// twice its yaw; its ends at ± L/2 along its yaw (end 1 along +x of the stick frame).
pub(crate) fn geometry(row: &schemas::scenes::SceneRow) -> [f64; SCENE_GEOMETRY] {
    let (s, c) = row.stick_yaw_rad.sin_cos();
    let (s2, c2) = (2.0 * row.stick_yaw_rad).sin_cos();
    let h = 0.5 * row.stick_length_m;
    [
        row.goal_x_m,
        row.goal_y_m,
        row.stick_x_m,
        row.stick_y_m,
        h * c2,
        h * s2,
        row.stick_x_m + h * c,
        row.stick_y_m + h * s,
        row.stick_x_m - h * c,
        row.stick_y_m - h * s,
    ]
}

fn column<'a, A: Array + 'static>(b: &'a RecordBatch, path: &str, name: &str) -> Result<&'a A> {
    b.column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<A>())
        .ok_or_else(|| {
            DatasetError::Schema(schemas::SchemaError::Column {
                path: path.into(),
                column: name.into(),
                message: "missing or mistyped".into(),
            })
        })
}

/// A list<f64> column as (values, offsets).
fn f64_list<'a>(b: &'a RecordBatch, path: &str, name: &str) -> Result<(&'a [f64], &'a [i32])> {
    let l: &ListArray = column(b, path, name)?;
    let values = l
        .values()
        .as_any()
        .downcast_ref::<Float64Array>()
        .ok_or_else(|| {
            DatasetError::Schema(schemas::SchemaError::Column {
                path: path.into(),
                column: name.into(),
                message: "items are not f64".into(),
            })
        })?;
    Ok((values.values(), l.offsets().as_ref()))
}

/// Row `i` of a list column given as (values, offsets).
fn list_row<'a>(l: (&'a [f64], &'a [i32]), i: usize) -> &'a [f64] {
    &l.0[l.1[i] as usize..l.1[i + 1] as usize]
}

type Key = (String, u32, u32);
/// Per (split, scene, skeleton).
type ByPair<T> = HashMap<Key, T>;

/// One shard's rollouts by (split, scene, skeleton): (rollout, completed, failure).
type Rollouts = HashMap<Key, Vec<(u32, bool, String, f64)>>;

impl Reader {
    fn wants(&self, split: &str) -> bool {
        self.cfg.split.as_deref().is_none_or(|s| s == split)
    }

    pub(crate) fn shard(&self, shard: &str) -> Result<Vec<Example>> {
        let src = &self.sources;
        // Scenes: the images, one action-object image per action used, built once per scene.
        let path = shard_file(&src.scenes, schemas::scenes::NAME, shard)?;
        // A shard of other splits only is skipped after reading its `split` column alone.
        if self.cfg.split.is_some() {
            let p = path.display().to_string();
            let mut any = false;
            for b in schemas::parquet_io::read_columns(
                &path,
                &schemas::scenes::schema(),
                &["split"],
                BATCH_ROWS,
            )? {
                let split: &StringArray = column(&b, &p, "split")?;
                any |= (0..b.num_rows()).any(|i| self.wants(split.value(i)));
            }
            if !any {
                return Ok(Vec::new());
            }
        }
        let mut scenes: HashMap<(String, u32), (SceneImages, [f64; SCENE_GEOMETRY])> =
            HashMap::new();
        for b in schemas::read_batches(&path, &schemas::scenes::schema())? {
            for row in schemas::scenes::from_batch(&b)? {
                if self.wants(&row.split) {
                    let g = geometry(&row);
                    scenes.insert((row.split, row.scene), (row.images, g));
                }
            }
        }
        if scenes.is_empty() {
            return Ok(Vec::new());
        }
        let mut images: HashMap<(String, u32, ActionId), Arc<[f32]>> = HashMap::new();
        // Solutions: the labels.
        let mut examples = self.solutions(shard, &scenes, &mut images)?;
        if let Some(mpc) = &src.mpc {
            let rollouts = self.rollouts(mpc, shard)?;
            let (mut trajectories, zs) = self.trajectories(mpc, shard, &rollouts)?;
            for ex in &mut examples {
                let key = (ex.split.clone(), ex.scene, ex.skeleton);
                let Some(rs) = rollouts.get(&key) else {
                    if ex.feasible {
                        return Err(artifact_err(
                            mpc,
                            format!(
                                "shard {shard}: no rollouts for the feasible {} scene {} skeleton {}",
                                ex.split, ex.scene, ex.skeleton
                            ),
                        ));
                    }
                    continue;
                };
                ex.trajectories = trajectories.remove(&key).unwrap_or_default();
                if ex.trajectories.is_empty() {
                    ex.mpc_failure = rs.first().map(|r| r.2.clone()).unwrap_or_default();
                } else {
                    // The labels of the path the trajectories start from.
                    ex.v1_star = rs[0].3;
                    ex.z_star = zs[&key];
                }
            }
        }
        Ok(examples)
    }

    fn solutions(
        &self,
        shard: &str,
        scenes: &HashMap<(String, u32), (SceneImages, [f64; SCENE_GEOMETRY])>,
        images: &mut HashMap<(String, u32, ActionId), Arc<[f32]>>,
    ) -> Result<Vec<Example>> {
        let lgp = &self.sources.lgp;
        let path = shard_file(lgp, schemas::solutions::NAME, shard)?;
        let p = path.display().to_string();
        // The dataset reads no multiplier: any row catalogue will do.
        let catalogue =
            schemas::parquet_io::file_metadata(&path, schemas::solutions::META_ROW_CATALOGUE)?
                .unwrap_or_default();
        let def = schemas::solutions::schema(&catalogue);
        let mut cols = vec!["split", "scene", "skeleton", "feasible", "cost", "z"];
        if self.cfg.lgp_paths {
            cols.push("q");
        }
        let mut out = Vec::new();
        for b in schemas::parquet_io::read_columns(&path, &def, &cols, BATCH_ROWS)? {
            let q = if self.cfg.lgp_paths {
                Some(f64_list(&b, &p, "q")?)
            } else {
                None
            };
            let split: &StringArray = column(&b, &p, "split")?;
            let scene: &UInt32Array = column(&b, &p, "scene")?;
            let skeleton: &UInt32Array = column(&b, &p, "skeleton")?;
            let feasible: &BooleanArray = column(&b, &p, "feasible")?;
            let cost: &Float64Array = column(&b, &p, "cost")?;
            let z: &Float64Array = column(&b, &p, "z")?;
            for i in 0..b.num_rows() {
                let (sp, sc, sk) = (split.value(i), scene.value(i), skeleton.value(i));
                let Some((img, geometry)) = scenes.get(&(sp.to_string(), sc)) else {
                    if self.wants(sp) {
                        return Err(artifact_err(
                            lgp,
                            format!("{p}: {sp} scene {sc} is not in the scenes shard {shard}"),
                        ));
                    }
                    continue;
                };
                let info = self.skeletons.get(&sk).ok_or_else(|| {
                    artifact_err(
                        lgp,
                        format!("{p}: skeleton {sk} is not in the skeletons table"),
                    )
                })?;
                let feasible = feasible.value(i);
                let ex_images = info
                    .actions
                    .iter()
                    .map(|&a| {
                        images
                            .entry((sp.to_string(), sc, a))
                            .or_insert_with(|| action_image(img, a, self.cfg.grasp_end1))
                            .clone()
                    })
                    .collect();
                out.push(Example {
                    split: sp.to_string(),
                    scene: sc,
                    skeleton: sk,
                    actions: info.actions.clone(),
                    feasible,
                    z_star: if feasible { z.value(i) } else { 0.0 },
                    v1_star: if feasible {
                        cost.value(i)
                    } else {
                        f64::INFINITY
                    },
                    images: ex_images,
                    width: img.width,
                    height: img.height,
                    geometry: *geometry,
                    trajectories: Vec::new(),
                    mpc_failure: String::new(),
                    lgp_q: match q {
                        Some((v, o)) if feasible => v[o[i] as usize..o[i + 1] as usize].to_vec(),
                        _ => Vec::new(),
                    },
                });
            }
        }
        Ok(out)
    }

    fn rollouts(&self, mpc: &Artifact, shard: &str) -> Result<Rollouts> {
        let path = shard_file(mpc, tt::ROLLOUTS_NAME, shard)?;
        let mut out: Rollouts = HashMap::new();
        for b in schemas::read_batches(&path, &tt::rollouts_schema())? {
            for r in tt::rollouts_from_batch(&b)? {
                if self.wants(&r.split) {
                    out.entry((r.split, r.scene, r.skeleton))
                        .or_default()
                        .push((r.rollout, r.completed, r.failure, r.nominal_cost));
                }
            }
        }
        Ok(out)
    }

    /// The shard's trajectories by (split, scene, skeleton), in rollout order; z* of each
    /// example is checked against its rows.
    fn trajectories(
        &self,
        mpc: &Artifact,
        shard: &str,
        rollouts: &Rollouts,
    ) -> Result<(ByPair<Vec<Trajectory>>, ByPair<f64>)> {
        let path = shard_file(mpc, tt::NAME, shard)?;
        let p = path.display().to_string();
        let cols = [
            "split",
            "scene",
            "skeleton",
            "rollout",
            "t",
            "phase",
            "q_prev",
            "dq",
            "v",
            "step_cost",
            "control_weight",
            "z",
            "hess_v",
            "hess_f",
            "active_row",
            "active_grad",
            "relaxed",
            "qp_solved",
            "converged",
        ];
        let mut out: HashMap<Key, Vec<Trajectory>> = HashMap::new();
        let mut zs: HashMap<Key, f64> = HashMap::new();
        let mut open: Option<(Key, u32)> = None;
        let w = self.cfg.weights;
        for b in schemas::parquet_io::read_columns(&path, &tt::schema(), &cols, BATCH_ROWS)? {
            let split: &StringArray = column(&b, &p, "split")?;
            let scene: &UInt32Array = column(&b, &p, "scene")?;
            let skeleton: &UInt32Array = column(&b, &p, "skeleton")?;
            let rollout: &UInt32Array = column(&b, &p, "rollout")?;
            let t: &UInt32Array = column(&b, &p, "t")?;
            let phase: &UInt32Array = column(&b, &p, "phase")?;
            let (q_prev, dq) = (f64_list(&b, &p, "q_prev")?, f64_list(&b, &p, "dq")?);
            let (hv, hf) = (f64_list(&b, &p, "hess_v")?, f64_list(&b, &p, "hess_f")?);
            let grads = f64_list(&b, &p, "active_grad")?;
            let labels: &ListArray = column(&b, &p, "active_row")?;
            let label_values = labels
                .values()
                .as_any()
                .downcast_ref::<StringArray>()
                .ok_or_else(|| {
                    artifact_err(mpc, format!("{p}: `active_row` items are not utf8"))
                })?;
            let label_offsets = labels.offsets();
            let v: &Float64Array = column(&b, &p, "v")?;
            let step_cost: &Float64Array = column(&b, &p, "step_cost")?;
            let cw: &Float64Array = column(&b, &p, "control_weight")?;
            let z: &Float64Array = column(&b, &p, "z")?;
            let relaxed: &BooleanArray = column(&b, &p, "relaxed")?;
            let qp_solved: &BooleanArray = column(&b, &p, "qp_solved")?;
            let converged: &BooleanArray = column(&b, &p, "converged")?;
            for i in 0..b.num_rows() {
                if !self.wants(split.value(i)) {
                    continue;
                }
                let key = (
                    split.value(i).to_string(),
                    scene.value(i),
                    skeleton.value(i),
                );
                let r = rollout.value(i);
                let at = || {
                    format!(
                        "{p}: {} scene {} skeleton {} rollout {r}",
                        key.0, key.1, key.2
                    )
                };
                if open.as_ref() != Some(&(key.clone(), r)) {
                    let meta = rollouts
                        .get(&key)
                        .and_then(|rs| rs.iter().find(|x| x.0 == r))
                        .ok_or_else(|| artifact_err(mpc, format!("{}: no `rollouts` row", at())))?;
                    out.entry(key.clone()).or_default().push(Trajectory {
                        rollout: r,
                        completed: meta.1,
                        failure: meta.2.clone(),
                        phase: Vec::new(),
                        q_prev: Vec::new(),
                        dq: Vec::new(),
                        v: Vec::new(),
                        step_cost: Vec::new(),
                        control_weight: Vec::new(),
                        hess_cost: Vec::new(),
                        hess_h: Vec::new(),
                        flags: Vec::new(),
                    });
                    open = Some((key.clone(), r));
                    zs.insert(key.clone(), z.value(i));
                }
                let tr = out
                    .get_mut(&key)
                    .and_then(|v| v.last_mut())
                    .expect("a trajectory was just opened");
                if t.value(i) as usize != tr.steps() + 1 {
                    return Err(artifact_err(
                        mpc,
                        format!(
                            "{}: step {} follows step {} (a rollout's rows must be consecutive)",
                            at(),
                            t.value(i),
                            tr.steps()
                        ),
                    ));
                }
                tr.phase.push(phase.value(i));
                tr.q_prev
                    .extend(list_row(q_prev, i).iter().map(|&x| x as f32));
                tr.dq.extend(list_row(dq, i).iter().map(|&x| x as f32));
                tr.v.push(v.value(i) as f32);
                tr.step_cost.push(step_cost.value(i) as f32);
                tr.control_weight.push(cw.value(i) as f32);
                // ∇²f + ∇²V, full.
                let (hv, hf) = (list_row(hv, i), list_row(hf, i));
                let base = tr.hess_cost.len();
                tr.hess_cost.resize(base + BLOCK, 0.0);
                let block = &mut tr.hess_cost[base..];
                for a in 0..DOF {
                    for c in a..DOF {
                        let k = sym_index(a, c);
                        let x = (hv[k] + hf[k]) as f32;
                        block[a * DOF + c] = x;
                        block[c * DOF + a] = x;
                    }
                }
                // Σ w a aᵀ over the active rows.
                let base = tr.hess_h.len();
                tr.hess_h.resize(base + BLOCK, 0.0);
                let block = &mut tr.hess_h[base..];
                let g = list_row(grads, i);
                let (lo, hi) = (label_offsets[i] as usize, label_offsets[i + 1] as usize);
                if g.len() != DOF * (hi - lo) {
                    return Err(artifact_err(
                        mpc,
                        format!(
                            "{} t {}: {} gradient values for {} active rows",
                            at(),
                            t.value(i),
                            g.len(),
                            hi - lo
                        ),
                    ));
                }
                for (n, k) in (lo..hi).enumerate() {
                    let label = label_values.value(k);
                    let kind = RowKind::of_label(label).ok_or_else(|| {
                        artifact_err(
                            mpc,
                            format!(
                                "{} t {}: active row `{label}` is of no known kind",
                                at(),
                                t.value(i)
                            ),
                        )
                    })?;
                    let weight = w.of(kind);
                    let a = &g[n * DOF..(n + 1) * DOF];
                    for r in 0..DOF {
                        let wr = weight * a[r] as f32;
                        for c in 0..DOF {
                            block[r * DOF + c] += wr * a[c] as f32;
                        }
                    }
                }
                let mut f = 0;
                if relaxed.value(i) {
                    f |= flags::RELAXED;
                }
                if !qp_solved.value(i) {
                    f |= flags::QP_FAILED;
                }
                if !converged.value(i) {
                    f |= flags::NOT_CONVERGED;
                }
                tr.flags.push(f);
            }
        }
        Ok((out, zs))
    }
}
