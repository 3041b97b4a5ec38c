//! Typed identities of the program's constraint rows ([`RowId`]): what a row constrains, stable
//! across iterations (a multiplier follows its row while collision pairs come and go with the
//! cull distance) and stored with each multiplier in the `solutions` table as a text label
//! that any reader decodes without this code ([`RowId::label`], [`RowId::parse`]).
//!
//! A label names bodies and joints, but what a label's row *is* also depends on the layout it
//! was written with: the order of the capsule list decides which body of a pair comes first,
//! and a phase end's rows are numbered by its term. [`catalogue`] describes that layout; the
//! `solutions` files carry it and a reader of another layout refuses them rather than attach
//! multipliers to other rows.

use std::fmt;

use world::collision::{ARM_CAPSULES, Body};
use world::kinematics::{Arm, DOF};

/// One constraint row of a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum RowId {
    /// Attachment continuity s_t = s_{t−1} (an equality, scaled by `nlp::CONTINUITY_SCALE`).
    Continuity,
    /// A touch's equality: component `axis` (0 = x, 1 = y, 2 = z) of TCP (or stick end) − goal.
    Touch { axis: u8 },
    /// Equality `k` (0..5) of a grasp or handover (`terms::grasp`, `terms::handover`).
    Grasp { k: u8 },
    /// q_j ≤ upper limit, joint j of the 14 (left arm first).
    JointUpper { joint: u8 },
    /// q_j ≥ lower limit.
    JointLower { joint: u8 },
    /// Inequality `k` (0..3) of a grasp or handover.
    GraspBound { k: u8 },
    /// margin − d(a, b) ≤ 0 at x_t (`point` 0) or at the step's interior point `point` of
    /// `collision_substeps + 1` (q = w·q_{t−1} + (1 − w)·q_t, w = 1 − point/(n + 1)).
    Collision { a: Body, b: Body, point: u8 },
}

const AXES: [&str; 3] = ["x", "y", "z"];
/// Equalities of a grasp or handover (`terms::grasp`, `terms::handover`).
pub const GRASP_EQ: usize = 5;
/// Inequalities of a grasp or handover.
pub const GRASP_INEQ: usize = 3;
/// Equalities of a touch (TCP or stick end at the goal).
pub const TOUCH_EQ: usize = 3;

impl RowId {
    /// Whether the row is an equality (else an inequality in ≤ 0 form).
    pub fn is_equality(self) -> bool {
        matches!(
            self,
            RowId::Continuity | RowId::Touch { .. } | RowId::Grasp { .. }
        )
    }

    /// Whether the row is linear in x_t: continuity and the joint limits.
    pub fn is_linear(self) -> bool {
        matches!(
            self,
            RowId::Continuity | RowId::JointUpper { .. } | RowId::JointLower { .. }
        )
    }

    /// The body pair of a collision row at x_t (point 0).
    pub fn pair_at_step(self) -> Option<(Body, Body)> {
        match self {
            RowId::Collision { a, b, point: 0 } => Some((a, b)),
            _ => None,
        }
    }

    /// The body pair and point of a collision row at an interior point of the step.
    pub fn interior_pair(self) -> Option<((Body, Body), u8)> {
        match self {
            RowId::Collision { a, b, point } if point > 0 => Some(((a, b), point)),
            _ => None,
        }
    }

    /// The row's label: `continuity`, `touch.x`, `grasp.eq3`, `limit.L.q4.upper`,
    /// `grasp.ineq1`, `collision.L.link3~stick` (at x_t) or `collision.L.palm~table@2`.
    pub fn label(self) -> String {
        self.to_string()
    }

    /// Reads a label back; the error names what in it is not a row of this build. Only the
    /// form [`RowId::label`] writes is accepted (no `+1`, `q04` or other spellings).
    pub fn parse(label: &str) -> Result<RowId, String> {
        let id = Self::parse_any(label)?;
        if id.label() != label {
            return Err(format!(
                "row label `{label}`: not in its written form `{id}`"
            ));
        }
        Ok(id)
    }

    fn parse_any(label: &str) -> Result<RowId, String> {
        let bad = |why: &str| format!("row label `{label}`: {why}");
        let index = |s: &str, n: usize, what: &str| -> Result<u8, String> {
            s.parse::<u8>()
                .ok()
                .filter(|k| (*k as usize) < n)
                .ok_or_else(|| bad(&format!("{what} `{s}` is not in 0..{n}")))
        };
        if label == "continuity" {
            return Ok(RowId::Continuity);
        }
        if let Some(axis) = label.strip_prefix("touch.") {
            let axis = AXES
                .iter()
                .position(|a| *a == axis)
                .ok_or_else(|| bad("the touch axis is not x, y or z"))?;
            return Ok(RowId::Touch { axis: axis as u8 });
        }
        if let Some(k) = label.strip_prefix("grasp.eq") {
            return Ok(RowId::Grasp {
                k: index(k, 5, "grasp equality")?,
            });
        }
        if let Some(k) = label.strip_prefix("grasp.ineq") {
            return Ok(RowId::GraspBound {
                k: index(k, 3, "grasp inequality")?,
            });
        }
        if let Some(rest) = label.strip_prefix("limit.") {
            let (joint, side) = rest
                .rsplit_once('.')
                .ok_or_else(|| bad("a limit is `limit.<arm>.q<n>.<upper|lower>`"))?;
            let (arm, q) = joint
                .split_once(".q")
                .ok_or_else(|| bad("a limit is `limit.<arm>.q<n>.<upper|lower>`"))?;
            let arm = parse_arm(arm).ok_or_else(|| bad(&format!("unknown arm `{arm}`")))?;
            let q = q
                .parse::<usize>()
                .ok()
                .filter(|q| (1..=7).contains(q))
                .ok_or_else(|| bad(&format!("joint `q{q}` is not q1..q7")))?;
            let joint = (arm.offset() + q - 1) as u8;
            return match side {
                "upper" => Ok(RowId::JointUpper { joint }),
                "lower" => Ok(RowId::JointLower { joint }),
                _ => Err(bad("a limit is `upper` or `lower`")),
            };
        }
        if let Some(rest) = label.strip_prefix("collision.") {
            let (pair, point) = match rest.split_once('@') {
                Some((pair, k)) => (
                    pair,
                    k.parse::<u8>().ok().filter(|k| *k > 0).ok_or_else(|| {
                        bad(&format!("interior point `{k}` is not a positive integer"))
                    })?,
                ),
                None => (rest, 0),
            };
            let (a, b) = pair
                .split_once('~')
                .ok_or_else(|| bad("a collision row is `collision.<body>~<body>`"))?;
            let body = |s: &str| {
                parse_body(s)
                    .ok_or_else(|| bad(&format!("no body `{s}` in this build's collision model")))
            };
            return Ok(RowId::Collision {
                a: body(a)?,
                b: body(b)?,
                point,
            });
        }
        Err(bad("unknown kind of row"))
    }
}

impl fmt::Display for RowId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            RowId::Continuity => write!(f, "continuity"),
            RowId::Touch { axis } => write!(f, "touch.{}", AXES[axis as usize]),
            RowId::Grasp { k } => write!(f, "grasp.eq{k}"),
            RowId::GraspBound { k } => write!(f, "grasp.ineq{k}"),
            RowId::JointUpper { joint } | RowId::JointLower { joint } => {
                let side = if matches!(self, RowId::JointUpper { .. }) {
                    "upper"
                } else {
                    "lower"
                };
                let arm = if (joint as usize) < DOF / 2 {
                    Arm::Left
                } else {
                    Arm::Right
                };
                write!(
                    f,
                    "limit.{}.q{}.{side}",
                    arm_label(arm),
                    joint as usize - arm.offset() + 1
                )
            }
            RowId::Collision { a, b, point } => {
                write!(f, "collision.{}~{}", body_label(a), body_label(b))?;
                if point > 0 {
                    write!(f, "@{point}")?;
                }
                Ok(())
            }
        }
    }
}

fn arm_label(arm: Arm) -> &'static str {
    match arm {
        Arm::Left => "L",
        Arm::Right => "R",
    }
}

fn parse_arm(s: &str) -> Option<Arm> {
    Arm::BOTH.into_iter().find(|a| arm_label(*a) == s)
}

/// `L.link3`, `R.palm`, `stick`, `goal`, `table`.
pub fn body_label(b: Body) -> String {
    match b {
        Body::Link { arm, group } => {
            format!("{}.{}", arm_label(arm), ARM_CAPSULES[group as usize].name)
        }
        Body::Stick => "stick".into(),
        Body::Goal => "goal".into(),
        Body::Table => "table".into(),
    }
}

fn parse_body(s: &str) -> Option<Body> {
    match s {
        "stick" => Some(Body::Stick),
        "goal" => Some(Body::Goal),
        "table" => Some(Body::Table),
        _ => {
            let (arm, name) = s.split_once('.')?;
            let group = ARM_CAPSULES.iter().position(|c| c.name == name)?;
            Some(Body::Link {
                arm: parse_arm(arm)?,
                group: group as u8,
            })
        }
    }
}

/// The layout that gives labels their meaning, as one line: the bodies in the collision
/// model's order (a pair's first body is the earlier one) and the row kinds with their counts.
/// The `solutions` table stores it; a reader whose build describes another layout refuses the
/// file.
pub fn catalogue() -> String {
    catalogue_of(&ARM_CAPSULES.map(|c| c.name))
}

/// [`catalogue`] for a capsule list with these names (in this order).
pub fn catalogue_of(capsules: &[&str]) -> String {
    let arm = |a: &str| {
        capsules
            .iter()
            .map(|c| format!("{a}.{c}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    format!(
        "rows 1; continuity; touch x y z; grasp eq0-{} ineq0-{}; limits L.q1-7 R.q1-7; bodies {} {} stick goal table",
        GRASP_EQ - 1,
        GRASP_INEQ - 1,
        arm("L"),
        arm("R")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every kind of row survives label → parse, and labels are distinct.
    #[test]
    fn labels_round_trip() {
        let l = Body::Link {
            arm: Arm::Left,
            group: 3,
        };
        let r = Body::Link {
            arm: Arm::Right,
            group: 9,
        };
        let rows = [
            RowId::Continuity,
            RowId::Touch { axis: 2 },
            RowId::Grasp { k: 4 },
            RowId::GraspBound { k: 0 },
            RowId::JointUpper { joint: 0 },
            RowId::JointLower { joint: 13 },
            RowId::Collision {
                a: l,
                b: Body::Stick,
                point: 0,
            },
            RowId::Collision {
                a: l,
                b: r,
                point: 7,
            },
            RowId::Collision {
                a: Body::Stick,
                b: Body::Table,
                point: 1,
            },
        ];
        let labels: Vec<String> = rows.iter().map(|r| r.label()).collect();
        assert_eq!(labels[5], "limit.R.q7.lower");
        assert_eq!(labels[7], "collision.L.link3~R.palm@7");
        for (row, label) in rows.iter().zip(&labels) {
            assert_eq!(RowId::parse(label).as_ref(), Ok(row), "{label}");
        }
        let mut unique = labels.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), labels.len());
    }

    /// Labels that are not rows of this build are errors that name the offending part.
    #[test]
    fn foreign_labels_are_errors() {
        for (label, what) in [
            ("collision.L.link9~stick", "no body `L.link9`"),
            ("limit.L.q8.upper", "q8"),
            ("grasp.eq5", "grasp equality"),
            ("touch.w", "axis"),
            ("spring", "unknown kind"),
            ("grasp.eq+1", "written form"),
            ("limit.L.q04.upper", "written form"),
            ("collision.L.link3~stick@01", "written form"),
        ] {
            let e = RowId::parse(label).unwrap_err();
            assert!(e.contains(label) && e.contains(what), "{label}: {e}");
        }
    }

    /// The catalogue changes with the order of the capsule list alone.
    #[test]
    fn the_catalogue_names_the_capsule_order() {
        let mut names = ARM_CAPSULES.map(|c| c.name);
        assert_eq!(catalogue_of(&names), catalogue());
        names.swap(0, 1);
        assert_ne!(catalogue_of(&names), catalogue());
    }
}
