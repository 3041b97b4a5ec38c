//! The symbolic level of LGP (DESIGN.md §5, paper §III): the logic domain as data and a
//! breadth-first skeleton search.
//!
//! State: who holds the stick (nobody, L or R) and whether the goal is touched. Each action
//! schema lists its preconditions and effects over those two variables and the objects it
//! operates on (which choose the action-object image channels, §IV-A). `touch` requires that
//! no arm holds the stick: the task is to touch the goal either directly or with the stick;
//! with that rule the search yields exactly the paper's 10 skeletons up to length 3.

use std::collections::VecDeque;

/// Symbolic state variables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Holder {
    Nobody,
    Left,
    Right,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SymState {
    pub holder: Holder,
    pub goal_touched: bool,
}

impl SymState {
    pub const INITIAL: SymState = SymState {
        holder: Holder::Nobody,
        goal_touched: false,
    };
}

/// A condition on the state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cond {
    HolderIs(Holder),
    HolderIsNot(Holder),
    GoalTouched(bool),
}

impl Cond {
    pub fn holds(&self, s: &SymState) -> bool {
        match *self {
            Cond::HolderIs(h) => s.holder == h,
            Cond::HolderIsNot(h) => s.holder != h,
            Cond::GoalTouched(t) => s.goal_touched == t,
        }
    }
}

/// An assignment made by an action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Effect {
    SetHolder(Holder),
    SetGoalTouched(bool),
}

/// What the geometric level does for an action (which constraints its phase gets).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Geometric {
    /// The arm's TCP touches the goal.
    Touch { left: bool },
    /// The arm grasps the stick (a handover if the other arm holds it).
    Grasp { left: bool },
    /// The held stick's end touches the goal.
    TouchStick { end1: bool },
}

/// A grounded action schema.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Action {
    pub name: &'static str,
    pub pre: Vec<Cond>,
    pub eff: Vec<Effect>,
    /// The (at most two) objects the action operates on, for the action-object images.
    pub objects: Vec<&'static str>,
    pub geometric: Geometric,
}

impl Action {
    pub fn applicable(&self, s: &SymState) -> bool {
        self.pre.iter().all(|c| c.holds(s))
    }
    pub fn apply(&self, s: &SymState) -> SymState {
        let mut n = *s;
        for e in &self.eff {
            match *e {
                Effect::SetHolder(h) => n.holder = h,
                Effect::SetGoalTouched(t) => n.goal_touched = t,
            }
        }
        n
    }
}

/// The stick-and-goal domain of the paper.
pub fn domain() -> Vec<Action> {
    use Cond::*;
    use Effect::*;
    let free = GoalTouched(false);
    vec![
        Action {
            name: "touch(L)",
            pre: vec![free, HolderIs(Holder::Nobody)],
            eff: vec![SetGoalTouched(true)],
            objects: vec!["goal"],
            geometric: Geometric::Touch { left: true },
        },
        Action {
            name: "touch(R)",
            pre: vec![free, HolderIs(Holder::Nobody)],
            eff: vec![SetGoalTouched(true)],
            objects: vec!["goal"],
            geometric: Geometric::Touch { left: false },
        },
        Action {
            name: "grasp(L)",
            pre: vec![free, HolderIsNot(Holder::Left)],
            eff: vec![SetHolder(Holder::Left)],
            objects: vec!["stick"],
            geometric: Geometric::Grasp { left: true },
        },
        Action {
            name: "grasp(R)",
            pre: vec![free, HolderIsNot(Holder::Right)],
            eff: vec![SetHolder(Holder::Right)],
            objects: vec!["stick"],
            geometric: Geometric::Grasp { left: false },
        },
        Action {
            name: "touchStick(end1)",
            pre: vec![free, HolderIsNot(Holder::Nobody)],
            eff: vec![SetGoalTouched(true)],
            objects: vec!["stick_end1", "goal"],
            geometric: Geometric::TouchStick { end1: true },
        },
        Action {
            name: "touchStick(end2)",
            pre: vec![free, HolderIsNot(Holder::Nobody)],
            eff: vec![SetGoalTouched(true)],
            objects: vec!["stick_end2", "goal"],
            geometric: Geometric::TouchStick { end1: false },
        },
    ]
}

/// A skeleton: indices into the domain's actions.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skeleton {
    pub actions: Vec<usize>,
}

/// Breadth-first search over symbolic states from the initial state, up to `max_len`
/// actions; a path ends when it reaches the goal and never revisits a state. The result is
/// ordered by length, then by the order of actions in the domain.
pub fn skeletons(domain: &[Action], max_len: usize) -> Vec<Skeleton> {
    let mut out = Vec::new();
    let mut queue: VecDeque<(Vec<usize>, Vec<SymState>)> =
        VecDeque::from([(Vec::new(), vec![SymState::INITIAL])]);
    while let Some((plan, states)) = queue.pop_front() {
        let s = *states.last().expect("a path has a state");
        if plan.len() >= max_len {
            continue;
        }
        for (i, a) in domain.iter().enumerate() {
            if !a.applicable(&s) {
                continue;
            }
            let n = a.apply(&s);
            if states.contains(&n) {
                continue;
            }
            let mut p = plan.clone();
            p.push(i);
            if n.goal_touched {
                out.push(Skeleton { actions: p });
            } else {
                let mut st = states.clone();
                st.push(n);
                queue.push_back((p, st));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(d: &[Action], s: &Skeleton) -> String {
        s.actions
            .iter()
            .map(|i| d[*i].name)
            .collect::<Vec<_>>()
            .join(" ")
    }

    #[test]
    fn the_search_finds_the_papers_ten_skeletons() {
        let d = domain();
        let all = skeletons(&d, 3);
        let by_len = |k: usize| all.iter().filter(|s| s.actions.len() == k).count();
        assert_eq!((by_len(1), by_len(2), by_len(3)), (2, 4, 4));
        let listed: Vec<String> = all.iter().map(|s| names(&d, s)).collect();
        assert_eq!(
            listed,
            [
                "touch(L)",
                "touch(R)",
                "grasp(L) touchStick(end1)",
                "grasp(L) touchStick(end2)",
                "grasp(R) touchStick(end1)",
                "grasp(R) touchStick(end2)",
                "grasp(L) grasp(R) touchStick(end1)",
                "grasp(L) grasp(R) touchStick(end2)",
                "grasp(R) grasp(L) touchStick(end1)",
                "grasp(R) grasp(L) touchStick(end2)",
            ]
        );
        assert_eq!(skeletons(&d, 2).len(), 6);
        assert_eq!(skeletons(&d, 1).len(), 2);
        // Longer searches find longer handover chains, never a revisited state.
        assert!(
            skeletons(&d, 4).len() == 10,
            "a 4th action could only revisit a holder state"
        );
    }
}
