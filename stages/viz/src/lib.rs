//! Rerun recordings of the world (DESIGN.md §11): one place that knows how a scene, the arms,
//! the stick, the camera and its images are drawn, shared by every stage that records.
//!
//! Entity paths: `world/table`, `world/arms/{left,right}` (link capsules), `world/stick`,
//! `world/goal`, `world/camera` (pinhole, with `depth`, `mask_goal`, `mask_stick`,
//! `mask_stick_end1`, `mask_stick_end2` beneath it). Recordings are side outputs: written
//! next to an artifact, never read by a stage.

use std::path::Path;

use nalgebra::{UnitQuaternion, Vector3};
use rerun::{RecordingStream, RecordingStreamBuilder};
use world::RobotState;
use world::collision::{Body, arm_capsules};
use world::kinematics::Arm;
use world::render::{Camera, Images};
use world::scene::{
    BUTTON_RADIUS_M, FLOOR_Z_M, GOAL_HEIGHT_M, Scene, StickPose, TABLE_THICKNESS_M, TABLE_X_M,
    TABLE_Y_M,
};

#[derive(Debug, thiserror::Error)]
pub enum VizError {
    #[error("recording {path}: {message}")]
    Rerun { path: String, message: String },
}

/// A blueprint id as the viewer's entity paths spell it (8-4-4-4-12 hex digits).
fn uuid_text(b: &[u8; 16]) -> String {
    let h: String = b.iter().map(|x| format!("{x:02x}")).collect();
    format!(
        "{}-{}-{}-{}-{}",
        &h[..8],
        &h[8..12],
        &h[12..16],
        &h[16..20],
        &h[20..]
    )
}

/// The layout every recording opens with (sent first into its file): the 3D view of `world`
/// large on the left, seen from where the scene's camera stands, looking where it looks; on
/// the right the plots above the text documents; the blueprint and selection panels folded
/// away (a click opens them). The ids are fixed, so the same recording
/// gets the same blueprint.
fn send_blueprint(rec: &RecordingStream, app_id: &'static str) -> rerun::RecordingStreamResult<()> {
    use rerun::blueprint::components as bpc;
    use rerun::external::re_sdk_types::blueprint::archetypes as bpa;
    let id = |n: u8| {
        [
            0x7a, 0x6b, 0x70, 0x74, 0, 0, 0x40, 0, 0x80, 0, 0, 0, 0, 0, 0, n,
        ]
    };
    let (v3d, plots, text, column, root) = (id(1), id(2), id(3), id(4), id(5));
    let (bp, storage) = RecordingStreamBuilder::new(app_id)
        .recording_id(format!("{app_id}-blueprint"))
        .blueprint()
        .memory()?;
    // The viewer tells blueprint data by this timeline.
    bp.set_time_sequence("blueprint", 0);
    let camera = world::render::Camera::new(1, 1);
    let target = camera.pos + camera.rot.column(2) * 1.2;
    bp.log(
        format!("view/{}", uuid_text(&v3d)),
        &bpa::ViewBlueprint::new("3D")
            .with_display_name("world")
            .with_space_origin("/world"),
    )?;
    bp.log(
        format!("view/{}/ViewContents", uuid_text(&v3d)),
        &bpa::ViewContents::new(["$origin/**"]),
    )?;
    bp.log(
        format!("view/{}/EyeControls3D", uuid_text(&v3d)),
        &bpa::EyeControls3D::new()
            .with_kind(bpc::Eye3DKind::Orbital)
            .with_position(to_f32(&camera.pos))
            .with_look_target(to_f32(&target))
            .with_eye_up([0.0f32, 0.0, 1.0]),
    )?;
    bp.log(
        format!("view/{}", uuid_text(&plots)),
        &bpa::ViewBlueprint::new("TimeSeries")
            .with_display_name("plots")
            .with_space_origin("/plots"),
    )?;
    bp.log(
        format!("view/{}/ViewContents", uuid_text(&plots)),
        &bpa::ViewContents::new(["$origin/**"]),
    )?;
    bp.log(
        format!("view/{}", uuid_text(&text)),
        &bpa::ViewBlueprint::new("TextDocument")
            .with_display_name("text")
            .with_space_origin("/"),
    )?;
    bp.log(
        format!("view/{}/ViewContents", uuid_text(&text)),
        &bpa::ViewContents::new(["+ /summary", "+ /outcome", "+ /solution", "+ /rollout"]),
    )?;
    bp.log(
        format!("container/{}", uuid_text(&column)),
        &bpa::ContainerBlueprint::new(bpc::ContainerKind::Vertical)
            .with_contents([
                format!("view/{}", uuid_text(&plots)),
                format!("view/{}", uuid_text(&text)),
            ])
            .with_row_shares([2.0f32, 1.0]),
    )?;
    bp.log(
        format!("container/{}", uuid_text(&root)),
        &bpa::ContainerBlueprint::new(bpc::ContainerKind::Horizontal)
            .with_contents([
                format!("view/{}", uuid_text(&v3d)),
                format!("container/{}", uuid_text(&column)),
            ])
            .with_col_shares([3.0f32, 1.0]),
    )?;
    bp.log(
        "viewport",
        &bpa::ViewportBlueprint::new()
            .with_root_container(bpc::RootContainer(rerun::datatypes::Uuid { bytes: root }))
            .with_auto_layout(bpc::AutoLayout(true.into()))
            .with_auto_views(bpc::AutoViews(false.into())),
    )?;
    for panel in ["blueprint_panel", "selection_panel"] {
        bp.log(
            panel,
            &bpa::PanelBlueprint::new().with_state(bpc::PanelState::Collapsed),
        )?;
    }
    let msgs = storage.take();
    if let Some(first) = msgs.first() {
        let cmd = rerun::external::re_log_types::BlueprintActivationCommand {
            blueprint_id: first.store_id().clone(),
            make_active: true,
            make_default: true,
        };
        rec.send_blueprint(msgs, cmd);
    }
    Ok(())
}

/// A recording being written to an `.rrd` file.
pub struct Recording {
    pub stream: RecordingStream,
    path: String,
}

impl Recording {
    /// Starts a recording saved to `path`. The application id names the stage; the recording
    /// id is given (derived from the artifact key and shard) so that re-written recordings of
    /// the same shard are the same recording to the viewer.
    pub fn create(app_id: &'static str, recording_id: &str, path: &Path) -> Result<Self, VizError> {
        let p = path.display().to_string();
        let err = |e: &dyn std::fmt::Display| VizError::Rerun {
            path: p.clone(),
            message: e.to_string(),
        };
        let stream = RecordingStreamBuilder::new(app_id)
            .recording_id(recording_id.to_string())
            .save(path)
            .map_err(|e| err(&e))?;
        send_blueprint(&stream, app_id).map_err(|e| err(&e))?;
        Ok(Self { stream, path: p })
    }

    fn err(&self, e: impl std::fmt::Display) -> VizError {
        VizError::Rerun {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    /// Flushes everything to disk.
    pub fn finish(self) -> Result<(), VizError> {
        self.stream.flush_blocking().map_err(|e| self.err(e))
    }

    /// The static parts: table and floor, and the world's up axis.
    pub fn log_static_world(&self) -> Result<(), VizError> {
        let r = &self.stream;
        r.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())
            .map_err(|e| self.err(e))?;
        let size = [
            (TABLE_X_M[1] - TABLE_X_M[0]) as f32,
            (TABLE_Y_M[1] - TABLE_Y_M[0]) as f32,
            TABLE_THICKNESS_M as f32,
        ];
        let centre = [
            0.5 * (TABLE_X_M[0] + TABLE_X_M[1]) as f32,
            0.5 * (TABLE_Y_M[0] + TABLE_Y_M[1]) as f32,
            -0.5 * TABLE_THICKNESS_M as f32,
        ];
        r.log_static(
            "world/table",
            &rerun::Boxes3D::from_centers_and_sizes([centre], [size])
                .with_colors([rerun::Color::from_rgb(170, 140, 110)])
                .with_fill_mode(rerun::FillMode::Solid),
        )
        .map_err(|e| self.err(e))?;
        r.log_static(
            "world/floor",
            &rerun::Boxes3D::from_centers_and_sizes(
                [[0.0, 0.0, FLOOR_Z_M as f32 - 0.005]],
                [[4.0, 4.0, 0.01]],
            )
            .with_colors([rerun::Color::from_rgb(90, 90, 90)]),
        )
        .map_err(|e| self.err(e))
    }

    /// The arms (as their collision capsules), the stick and the goal, for one configuration.
    pub fn log_scene(
        &self,
        scene: &Scene,
        robot: &RobotState,
        stick: &StickPose,
    ) -> Result<(), VizError> {
        self.log_scene_with_stick(scene, robot, stick.ends(robot, scene))
    }

    /// As [`Recording::log_scene`], with the stick wherever its axis ends (end 1, end 2) are:
    /// a stick the physics moved.
    pub fn log_scene_with_stick(
        &self,
        scene: &Scene,
        robot: &RobotState,
        (e1, e2): (Vector3<f64>, Vector3<f64>),
    ) -> Result<(), VizError> {
        let colours = [
            rerun::Color::from_rgb(200, 200, 230),
            rerun::Color::from_rgb(230, 210, 200),
            rerun::Color::from_rgb(40, 170, 60),
        ];
        self.log_bodies("world", scene, robot, (e1, e2), colours)?;
        let r = &self.stream;
        r.log(
            "world/stick/ends",
            &rerun::Points3D::new([to_f32(&e1), to_f32(&e2)])
                .with_labels(["end 1", "end 2"])
                .with_radii([0.012]),
        )
        .map_err(|e| self.err(e))?;
        let g = scene.goal();
        r.log(
            "world/goal",
            &rerun::Cylinders3D::from_lengths_and_radii(
                [GOAL_HEIGHT_M as f32],
                [BUTTON_RADIUS_M as f32],
            )
            .with_centers([[g.x as f32, g.y as f32, 0.5 * GOAL_HEIGHT_M as f32]])
            .with_colors([rerun::Color::from_rgb(220, 30, 30)]),
        )
        .map_err(|e| self.err(e))
    }

    /// A second, translucent copy of the arms and the stick under `world/<name>` (a nominal
    /// path beside the executed one).
    pub fn log_ghost(
        &self,
        name: &str,
        scene: &Scene,
        robot: &RobotState,
        stick: &StickPose,
    ) -> Result<(), VizError> {
        let grey = rerun::Color::from_unmultiplied_rgba(120, 120, 120, 90);
        self.log_bodies(
            &format!("world/{name}"),
            scene,
            robot,
            stick.ends(robot, scene),
            [
                grey,
                grey,
                rerun::Color::from_unmultiplied_rgba(40, 170, 60, 90),
            ],
        )
    }

    /// The arms' capsules under `<root>/arms/{left,right}` and the stick under `<root>/stick`.
    fn log_bodies(
        &self,
        root: &str,
        scene: &Scene,
        robot: &RobotState,
        (e1, e2): (Vector3<f64>, Vector3<f64>),
        colours: [rerun::Color; 3],
    ) -> Result<(), VizError> {
        let r = &self.stream;
        let caps = arm_capsules(robot);
        for (arm, colour) in Arm::BOTH.into_iter().zip(colours) {
            let mine: Vec<_> = caps
                .iter()
                .filter(|c| matches!(c.body, Body::Link { arm: a, .. } if a == arm))
                .collect();
            let path = format!(
                "{root}/arms/{}",
                if arm == Arm::Left { "left" } else { "right" }
            );
            r.log(
                path.as_str(),
                &capsules(mine.iter().map(|c| (c.a, c.b, c.radius_m)), colour)
                    .with_labels(mine.iter().map(|c| c.name())),
            )
            .map_err(|e| self.err(e))?;
        }
        r.log(
            format!("{root}/stick"),
            &capsules([(e2, e1, scene.stick_radius_m)], colours[2]),
        )
        .map_err(|e| self.err(e))
    }

    /// A text document at `path` (a title or a summary).
    pub fn log_text(&self, path: &str, text: &str) -> Result<(), VizError> {
        self.stream
            .log_static(path, &rerun::TextDocument::new(text))
            .map_err(|e| self.err(e))
    }

    /// One scalar at the current time (a point of a plot).
    pub fn log_scalar(&self, path: &str, value: f64) -> Result<(), VizError> {
        self.stream
            .log(path, &rerun::Scalars::new([value]))
            .map_err(|e| self.err(e))
    }

    /// The camera as a pinhole at its pose, with what it saw beneath it.
    pub fn log_camera(&self, camera: &Camera, images: &Images) -> Result<(), VizError> {
        let r = &self.stream;
        let cols = [0, 1, 2]
            .map(|k| rerun::datatypes::Vec3D::from(to_f32(&camera.rot.column(k).into_owned())));
        r.log(
            "world/camera",
            &rerun::Transform3D::from_translation_mat3x3(
                to_f32(&camera.pos),
                rerun::datatypes::Mat3x3::from(cols),
            ),
        )
        .map_err(|e| self.err(e))?;
        let res = [images.width as f32, images.height as f32];
        r.log(
            "world/camera",
            &rerun::Pinhole::from_focal_length_and_resolution([camera.focal_px as f32; 2], res),
        )
        .map_err(|e| self.err(e))?;
        let wh = [images.width as u32, images.height as u32];
        let bytes: Vec<u8> = images
            .depth_m
            .iter()
            .flat_map(|d| d.to_le_bytes())
            .collect();
        r.log(
            "world/camera/depth",
            &rerun::DepthImage::from_data_type_and_bytes(bytes, wh, rerun::ChannelDatatype::F32)
                .with_meter(1.0),
        )
        .map_err(|e| self.err(e))?;
        for (name, m) in [
            ("mask_goal", &images.goal),
            ("mask_stick", &images.stick),
            ("mask_stick_end1", &images.stick_end1),
            ("mask_stick_end2", &images.stick_end2),
        ] {
            let l8: Vec<u8> = m.iter().map(|v| v.saturating_mul(255)).collect();
            r.log(
                format!("world/camera/{name}"),
                &rerun::Image::from_l8(l8, wh),
            )
            .map_err(|e| self.err(e))?;
        }
        Ok(())
    }
}

fn to_f32(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

/// Capsules from axis end points: Rerun's capsules run along their local +z from the origin.
fn capsules(
    items: impl IntoIterator<Item = (Vector3<f64>, Vector3<f64>, f64)>,
    colour: rerun::Color,
) -> rerun::Capsules3D {
    let mut lengths = Vec::new();
    let mut radii = Vec::new();
    let mut translations = Vec::new();
    let mut rotations = Vec::new();
    for (a, b, r) in items {
        let d = b - a;
        let q = UnitQuaternion::rotation_between(&Vector3::z(), &d).unwrap_or_else(|| {
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
        lengths.push(d.norm() as f32);
        radii.push(r as f32);
        translations.push(to_f32(&a));
        let c = q.coords; // (x, y, z, w)
        rotations.push(rerun::Quaternion::from_xyzw([
            c.x as f32, c.y as f32, c.z as f32, c.w as f32,
        ]));
    }
    let n = lengths.len();
    rerun::Capsules3D::from_lengths_and_radii(lengths, radii)
        .with_translations(translations)
        .with_quaternions(rotations)
        .with_colors(std::iter::repeat_n(colour, n))
}
