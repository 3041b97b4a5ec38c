//! The `skeletons` stage: the symbolic search's action sequences (`lgp::logic`) as the
//! `skeletons` table (`schemas::skeletons`), one unsharded file.

use std::sync::Arc;

use pipeline::{
    Inputs, ParamSpec, ShardCtx, ShardOutcome, ShardSpec, Stage, StageConfig, StageError,
};
use schemas::skeletons::{self as table, SkeletonRow};

/// The `skeletons` stage: one unsharded table.
pub struct Skeletons;

pub fn stage() -> Arc<dyn Stage> {
    Arc::new(Skeletons)
}

/// The search's result as table rows.
pub fn skeleton_rows(max_length: usize) -> Vec<SkeletonRow> {
    let d = lgp::logic::domain();
    lgp::logic::skeletons(&d, max_length)
        .iter()
        .enumerate()
        .map(|(i, s)| SkeletonRow {
            skeleton: i as u32,
            actions: s.actions.iter().map(|a| d[*a].name.to_string()).collect(),
            objects: s.actions.iter().map(|a| d[*a].objects.join("+")).collect(),
            action_ids: s
                .actions
                .iter()
                .map(|a| {
                    table::ActionId::of_name(d[*a].name)
                        .expect(
                            "every domain action has a stable id in schemas::skeletons::ActionId",
                        )
                        .id()
                })
                .collect(),
        })
        .collect()
}

impl Stage for Skeletons {
    fn name(&self) -> &'static str {
        "skeletons"
    }
    /// 2: the table in its own folder (`skeletons/`), with `action_ids`.
    fn version(&self) -> u32 {
        2
    }
    fn params(&self) -> Vec<ParamSpec> {
        vec![ParamSpec::int(
            "max_length",
            1,
            6,
            3,
            "longest action sequence searched (paper: 3)",
        )]
    }
    fn inputs(&self) -> Vec<&'static str> {
        vec![]
    }
    fn shards(&self, _: &StageConfig, _: &Inputs) -> Result<Vec<ShardSpec>, StageError> {
        Ok(vec![ShardSpec {
            id: "skeletons".into(),
            items: 1,
            params: serde_json::Value::Null,
        }])
    }
    fn run_shard(&self, ctx: &ShardCtx<'_>) -> Result<ShardOutcome, StageError> {
        let rows = skeleton_rows(ctx.config.usize("max_length")?);
        let batch = table::to_batch(&rows).map_err(|e| StageError::failed("skeletons", e))?;
        ctx.write_table(&table::schema(), batch)
    }
}

/// Reads a `skeletons` artifact (hash-checked, schema-checked).
pub fn read_skeletons(
    artifact: &pipeline::store::Artifact,
) -> Result<Vec<SkeletonRow>, StageError> {
    pipeline::stage::read_table(artifact, &table::schema(), table::from_batch)
}

#[cfg(test)]
mod tests {
    #[test]
    fn rows_name_actions_and_their_objects() {
        let rows = super::skeleton_rows(3);
        assert_eq!(rows.len(), 10);
        assert_eq!(
            rows[6].actions,
            ["grasp(L)", "grasp(R)", "touchStick(end1)"]
        );
        assert_eq!(rows[6].objects, ["stick", "stick", "stick_end1+goal"]);
        assert_eq!(rows[0].objects, ["goal"]);
        assert_eq!(rows[6].action_ids, [2, 3, 4]);
    }

    /// The stable ids name the domain's actions and their objects: every action of the logic
    /// domain has an id whose name and objects are the domain's.
    #[test]
    fn every_domain_action_has_its_stable_id_with_the_same_objects() {
        use schemas::skeletons::ActionId;
        let d = lgp::logic::domain();
        assert_eq!(d.len(), ActionId::COUNT);
        for a in &d {
            let id = ActionId::of_name(a.name).unwrap_or_else(|| panic!("no id for {}", a.name));
            let objects: Vec<&str> = id.objects().iter().map(|o| o.name()).collect();
            assert_eq!(objects, a.objects, "{}", a.name);
            assert_eq!(ActionId::from_id(id.id()), Some(id));
        }
    }
}
