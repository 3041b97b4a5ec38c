//! The `scenes` stage: samples the 6-D scene parameters of DESIGN.md §4 for the train, val and
//! test splits and writes them as the `scenes` table (`schemas::scenes`).
//!
//! Each scene has its own seed, derived from its split's seed and its index, so a shard (a
//! block of consecutive scenes of one split) is independent of every other shard, of the
//! thread count and of which shards a resumed run recomputes. A draw that breaks a placement
//! rule (stick off the table, stick on the goal button, stick or goal on an arm's base, goal or a
//! stick end outside the camera's view) is
//! redrawn from the same scene stream; `attempts` records how many draws it took.
//!
//! Each scene is rendered with the arms at home (`world::render`): depth and the four amodal
//! masks, at the resolution the config gives. A sample of the scenes of each split (every
//! k-th, at most `record` of them) is also written to a Rerun recording per shard,
//! `<shard>.rrd`, beside the Parquet file: a side output that no stage reads.

use std::sync::Arc;

use pipeline::{
    Inputs, ParamSpec, ShardCtx, ShardOutcome, ShardSpec, Stage, StageConfig, StageError,
    derive_seed,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use schemas::scenes::{self as table, SceneImages, SceneRow};
use world::render::{Camera, render};
use world::{Scene, fk, q_home};

use world::kinematics::BASE_M;
use world::scene::{BUTTON_RADIUS_M, STICK_RADIUS_M, TABLE_X_M, TABLE_Y_M};

/// Keep-out radius around an arm base's axis (the Panda's base link is ~0.11 m in radius).
pub const BASE_KEEPOUT_M: f64 = 0.13;
/// Clearance between the stick and the table edge and the goal button.
pub const CLEARANCE_M: f64 = 0.01;
/// How far inside a 64-pixel-high image the goal and the stick's ends must project.
pub const VIEW_MARGIN_PX: f64 = 1.0;
/// Draws per scene before the boxes are declared impossible.
pub const MAX_ATTEMPTS: u32 = 10_000;

pub const SPLITS: [&str; 3] = ["train", "val", "test"];

/// The stage.
pub struct Scenes;

pub fn stage() -> Arc<dyn Stage> {
    Arc::new(Scenes)
}

/// The sampling boxes and split sizes, read from the stage config.
#[derive(Debug, Clone)]
pub struct SceneBoxes {
    pub goal_x: [f64; 2],
    pub goal_y: [f64; 2],
    pub stick_x: [f64; 2],
    pub stick_y: [f64; 2],
    pub stick_yaw: [f64; 2],
    pub stick_length: [f64; 2],
}

impl SceneBoxes {
    pub fn from_config(c: &StageConfig) -> Result<Self, StageError> {
        Ok(Self {
            goal_x: c.range("goal_x")?,
            goal_y: c.range("goal_y")?,
            stick_x: c.range("stick_x")?,
            stick_y: c.range("stick_y")?,
            stick_yaw: c.range("stick_yaw")?,
            stick_length: c.range("stick_length")?,
        })
    }
}

/// Samples scene `index` of a split from its own seed.
pub fn sample_scene(
    split: &str,
    split_seed: u64,
    index: u32,
    boxes: &SceneBoxes,
) -> Result<SceneRow, StageError> {
    let seed = derive_seed(split_seed, &["scenes", &index.to_string()]);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut draw = |r: [f64; 2]| r[0] + (r[1] - r[0]) * rng.random::<f64>();
    for attempt in 1..=MAX_ATTEMPTS {
        let row = SceneRow {
            split: split.to_string(),
            scene: index,
            seed,
            goal_x_m: draw(boxes.goal_x),
            goal_y_m: draw(boxes.goal_y),
            stick_x_m: draw(boxes.stick_x),
            stick_y_m: draw(boxes.stick_y),
            stick_yaw_rad: draw(boxes.stick_yaw),
            stick_length_m: draw(boxes.stick_length),
            attempts: attempt,
            images: SceneImages::default(),
        };
        if placement_ok(&row) {
            return Ok(row);
        }
    }
    Err(StageError::Config {
        stage: "scenes".into(),
        message: format!(
            "no valid placement for {split} scene {index} in {MAX_ATTEMPTS} draws; widen the boxes"
        ),
    })
}

/// The world-model view of a scene row.
pub fn world_scene(row: &SceneRow) -> Scene {
    Scene::new(
        [row.goal_x_m, row.goal_y_m],
        [row.stick_x_m, row.stick_y_m],
        row.stick_yaw_rad,
        row.stick_length_m,
    )
}

/// Renders a scene's initial view (arms at home, stick resting) into its row.
pub fn render_scene(row: &mut SceneRow, camera: &Camera) -> world::render::Images {
    let scene = world_scene(row);
    let img = render(camera, &scene, &fk(&q_home()), &scene.stick_resting());
    row.images = SceneImages {
        width: img.width as u32,
        height: img.height as u32,
        depth_m: img.depth_m.clone(),
        goal: img.goal.clone(),
        stick: img.stick.clone(),
        stick_end1: img.stick_end1.clone(),
        stick_end2: img.stick_end2.clone(),
    };
    img
}

/// Whether scene `index` of a split of `n` scenes is in the recorded sample: every k-th scene
/// with k = ⌈n / max⌉, so a small split is recorded whole and a large one evenly.
pub fn recorded(index: u32, n: u32, max: u32) -> bool {
    if max == 0 {
        return false;
    }
    let stride = n.div_ceil(max).max(1);
    index.is_multiple_of(stride) && index / stride < max
}

/// The stick's end points in the table plane: (end 1, end 2).
pub fn stick_ends(row: &SceneRow) -> ([f64; 2], [f64; 2]) {
    let (s, c) = row.stick_yaw_rad.sin_cos();
    let h = 0.5 * row.stick_length_m;
    (
        [row.stick_x_m + h * c, row.stick_y_m + h * s],
        [row.stick_x_m - h * c, row.stick_y_m - h * s],
    )
}

/// Distance in the plane from `p` to the segment [a, b].
fn point_segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let on_table = |xy: [f64; 2]| nalgebra::Vector3::new(xy[0], xy[1], 0.0);
    world::collision::point_segment_distance(&on_table(p), &on_table(a), &on_table(b))
}

/// The placement rules of a physically possible scene.
pub fn placement_ok(row: &SceneRow) -> bool {
    let (e1, e2) = stick_ends(row);
    let margin = STICK_RADIUS_M + CLEARANCE_M;
    let on_table = |p: [f64; 2]| {
        p[0] >= TABLE_X_M[0] + margin
            && p[0] <= TABLE_X_M[1] - margin
            && p[1] >= TABLE_Y_M[0] + margin
            && p[1] <= TABLE_Y_M[1] - margin
    };
    let goal = [row.goal_x_m, row.goal_y_m];
    // Everything the policy must act on is in the camera's view: the goal and both stick
    // ends project at least VIEW_MARGIN_PX inside a square image (any resolution: the rule
    // is in units of the image height).
    let camera = Camera::new(64, 64);
    let visible = |p: [f64; 2], z: f64| {
        let (u, v, depth) = camera.project(&nalgebra::Vector3::new(p[0], p[1], z));
        let (lo, hi) = (VIEW_MARGIN_PX, 64.0 - VIEW_MARGIN_PX);
        depth > 0.0 && (lo..=hi).contains(&u) && (lo..=hi).contains(&v)
    };
    visible(goal, world::scene::GOAL_HEIGHT_M)
        && visible(e1, STICK_RADIUS_M)
        && visible(e2, STICK_RADIUS_M)
        && on_table(e1)
        && on_table(e2)
        && point_segment_distance(goal, e1, e2) > STICK_RADIUS_M + BUTTON_RADIUS_M + CLEARANCE_M
        && BASE_M.iter().all(|b| {
            let b = [b[0], b[1]];
            point_segment_distance(b, e1, e2) > BASE_KEEPOUT_M + STICK_RADIUS_M
                && point_segment_distance(b, goal, goal) > BASE_KEEPOUT_M + BUTTON_RADIUS_M
        })
}

#[derive(serde::Serialize, serde::Deserialize)]
struct ShardParams {
    split: String,
    split_seed: u64,
    split_size: u32,
    start: u32,
    count: u32,
}

impl Stage for Scenes {
    fn name(&self) -> &'static str {
        "scenes"
    }

    /// 4: one folder per table (`scenes/`), recordings in `recordings/`.
    fn version(&self) -> u32 {
        4
    }

    fn params(&self) -> Vec<ParamSpec> {
        let pi = std::f64::consts::PI;
        vec![
            ParamSpec::int(
                "train",
                0,
                10_000_000,
                100,
                "scenes in the train split (paper: 10,000)",
            ),
            ParamSpec::int(
                "val",
                0,
                10_000_000,
                20,
                "scenes in the val split (paper: 1,000)",
            ),
            ParamSpec::int(
                "test",
                0,
                10_000_000,
                20,
                "scenes in the test split (paper: 1,000)",
            ),
            ParamSpec::int("train_seed", 0, (1 << 53) - 1, 1, "seed of the train split"),
            ParamSpec::int("val_seed", 0, (1 << 53) - 1, 2, "seed of the val split"),
            ParamSpec::int("test_seed", 0, (1 << 53) - 1, 3, "seed of the test split"),
            ParamSpec::int("shard_size", 1, 1_000_000, 256, "scenes per shard"),
            ParamSpec::range(
                "goal_x",
                TABLE_X_M[0],
                TABLE_X_M[1],
                [-0.9, 0.9],
                "goal x box (m)",
            ),
            ParamSpec::range(
                "goal_y",
                TABLE_Y_M[0],
                TABLE_Y_M[1],
                [0.0, 0.7],
                "goal y box (m)",
            ),
            ParamSpec::range(
                "stick_x",
                TABLE_X_M[0],
                TABLE_X_M[1],
                [-1.0, 1.0],
                "stick centre x box (m); calibrated, see ARCHITECTURE.md",
            ),
            ParamSpec::range(
                "stick_y",
                TABLE_Y_M[0],
                TABLE_Y_M[1],
                [0.0, 0.7],
                "stick centre y box (m); calibrated, see ARCHITECTURE.md",
            ),
            ParamSpec::range("stick_yaw", -pi, pi, [-pi, pi], "stick yaw box (rad)"),
            ParamSpec::range("stick_length", 0.1, 1.5, [0.3, 0.6], "stick length box (m)"),
            ParamSpec::int("image_width", 8, 1024, 64, "depth image width (px)"),
            ParamSpec::int("image_height", 8, 1024, 64, "depth image height (px)"),
            ParamSpec::int(
                "record",
                0,
                1_000_000,
                8,
                "scenes per split written to Rerun recordings",
            ),
        ]
    }

    fn inputs(&self) -> Vec<&'static str> {
        vec![]
    }

    fn validate(&self, config: &StageConfig) -> Result<(), StageError> {
        SceneBoxes::from_config(config).map(|_| ())
    }

    fn shards(&self, config: &StageConfig, _inputs: &Inputs) -> Result<Vec<ShardSpec>, StageError> {
        let size = config.usize("shard_size")?.max(1);
        let mut out = Vec::new();
        for split in SPLITS {
            let n = config.usize(split)?;
            let split_seed = config.int(&format!("{split}_seed"))? as u64;
            for (block, start) in (0..n).step_by(size).enumerate() {
                let count = size.min(n - start);
                let params = ShardParams {
                    split: split.into(),
                    split_seed,
                    split_size: n as u32,
                    start: start as u32,
                    count: count as u32,
                };
                out.push(ShardSpec {
                    id: format!("{split}-{block:05}"),
                    items: count as u64,
                    params: serde_json::to_value(params)
                        .map_err(|e| StageError::failed("scenes", e))?,
                });
            }
        }
        Ok(out)
    }

    fn run_shard(&self, ctx: &ShardCtx<'_>) -> Result<ShardOutcome, StageError> {
        let p: ShardParams = serde_json::from_value(ctx.shard.params.clone())
            .map_err(|e| StageError::failed("scenes", e))?;
        let boxes = SceneBoxes::from_config(ctx.config)?;
        let camera = Camera::new(
            ctx.config.usize("image_width")?,
            ctx.config.usize("image_height")?,
        );
        let record = ctx.config.int("record")? as u32;
        let mut rows = Vec::with_capacity(p.count as usize);
        let mut recording: Option<viz::Recording> = None;
        for i in p.start..p.start + p.count {
            ctx.cancel.check()?;
            let mut row = sample_scene(&p.split, p.split_seed, i, &boxes)?;
            let img = render_scene(&mut row, &camera);
            if recorded(i, p.split_size, record) {
                if recording.is_none() {
                    let rec = viz::Recording::create(
                        "tampkit_scenes",
                        &format!("scenes-{}-{}", ctx.key, ctx.shard.id),
                        &ctx.recording_path(&ctx.shard.id)?,
                    )
                    .map_err(|e| StageError::failed("scenes", e))?;
                    rec.log_static_world()
                        .map_err(|e| StageError::failed("scenes", e))?;
                    recording = Some(rec);
                }
                if let Some(rec) = &recording {
                    rec.stream.set_time_sequence("scene", i64::from(i));
                    let scene = world_scene(&row);
                    rec.log_scene(&scene, &fk(&q_home()), &scene.stick_resting())
                        .map_err(|e| StageError::failed("scenes", e))?;
                    rec.log_camera(&camera, &img)
                        .map_err(|e| StageError::failed("scenes", e))?;
                }
            }
            rows.push(row);
        }
        if let Some(rec) = recording {
            rec.finish().map_err(|e| StageError::failed("scenes", e))?;
        }
        let batch = table::to_batch(&rows).map_err(|e| StageError::failed("scenes", e))?;
        ctx.write_table(&table::schema(), batch)
    }
}

/// Reads every scene of a `scenes` artifact (hash-checked, schema-checked), in shard order.
pub fn read_scenes(artifact: &pipeline::store::Artifact) -> Result<Vec<SceneRow>, StageError> {
    pipeline::stage::read_table(artifact, &table::schema(), table::from_batch)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn boxes() -> SceneBoxes {
        let c = StageConfig {
            stage: "scenes".into(),
            values: Scenes
                .params()
                .into_iter()
                .map(|p| (p.key.to_string(), p.default))
                .collect(),
            seed: 0,
        };
        SceneBoxes::from_config(&c).unwrap()
    }

    #[test]
    fn scenes_are_reproducible_and_in_their_boxes() {
        let b = boxes();
        for i in 0..500 {
            let r = sample_scene("train", 1, i, &b).unwrap();
            assert_eq!(r, sample_scene("train", 1, i, &b).unwrap());
            assert!(placement_ok(&r));
            assert!((b.goal_x[0]..=b.goal_x[1]).contains(&r.goal_x_m));
            assert!((b.stick_length[0]..=b.stick_length[1]).contains(&r.stick_length_m));
        }
        assert_ne!(
            sample_scene("train", 1, 0, &b).unwrap().goal_x_m,
            sample_scene("train", 2, 0, &b).unwrap().goal_x_m
        );
    }

    #[test]
    fn placement_rules_reject_a_stick_on_the_goal_and_off_the_table() {
        let mut r = sample_scene("test", 3, 0, &boxes()).unwrap();
        r.goal_x_m = r.stick_x_m;
        r.goal_y_m = r.stick_y_m;
        assert!(!placement_ok(&r));
        let mut r = sample_scene("test", 3, 1, &boxes()).unwrap();
        r.stick_x_m = TABLE_X_M[1];
        assert!(!placement_ok(&r));
    }

    #[test]
    fn the_recorded_sample_spreads_over_the_split() {
        let all: Vec<u32> = (0..10).filter(|i| recorded(*i, 10, 16)).collect();
        assert_eq!(
            all,
            (0..10).collect::<Vec<_>>(),
            "a small split is recorded whole"
        );
        let some: Vec<u32> = (0..1000).filter(|i| recorded(*i, 1000, 8)).collect();
        assert_eq!(some, [0, 125, 250, 375, 500, 625, 750, 875]);
        assert!(!(0..100).any(|i| recorded(i, 100, 0)));
    }

    #[test]
    fn impossible_boxes_are_an_error_naming_the_scene() {
        let mut b = boxes();
        b.stick_x = [0.4, 0.4];
        b.stick_y = [-0.3, -0.3]; // on the right arm's base
        let e = sample_scene("val", 2, 5, &b).unwrap_err().to_string();
        assert!(e.contains("val scene 5"), "{e}");
    }
}
