//! The tabletop: a catalogue of objects and receptacles, tasks over them, and random scenes in
//! which a task is feasible but not the only feasible one.

use serde::{Deserialize, Serialize};

use crate::Rng;
use crate::error::{Error, Result};

/// How an item is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    /// A cuboid of `size` (x, y, z) metres.
    Box,
    /// An upright cylinder: diameter `size[0]`, height `size[2]`.
    Cylinder,
    /// A ball of diameter `size[0]`.
    Sphere,
    /// An open box (receptacle): outer `size`, walls open at the top.
    OpenBox,
    /// A bowl (receptacle): rim diameter `size[0]`, floor diameter `size[1]`, height `size[2]`.
    Bowl,
}

/// A surface pattern on top of the base colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pattern {
    /// The base colour only.
    Plain,
    /// Stripes of the second colour across the item.
    Stripes,
    /// Spots of the second colour.
    Spots,
}

/// One entry of the catalogue.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kind {
    /// Catalogue name.
    pub name: &'static str,
    /// Base colour, sRGB.
    pub colour: [u8; 3],
    /// Colour of the pattern, sRGB.
    pub second_colour: [u8; 3],
    /// The pattern.
    pub pattern: Pattern,
    /// The shape.
    pub shape: Shape,
    /// Metres; meaning depends on the shape.
    pub size: [f64; 3],
}

const fn kind(
    name: &'static str,
    colour: [u8; 3],
    shape: Shape,
    size: [f64; 3],
    pattern: Pattern,
    second_colour: [u8; 3],
) -> Kind {
    Kind {
        name,
        colour,
        second_colour,
        pattern,
        shape,
        size,
    }
}

/// Objects that can be poked or picked up. No colour is near the gripper's magenta.
pub const OBJECTS: [Kind; 8] = [
    kind(
        "hippo",
        [128, 134, 158],
        Shape::Box,
        [0.075, 0.045, 0.042],
        Pattern::Plain,
        [0, 0, 0],
    ),
    kind(
        "dumpling",
        [236, 226, 194],
        Shape::Sphere,
        [0.048, 0.048, 0.048],
        Pattern::Plain,
        [0, 0, 0],
    ),
    kind(
        "jaguar",
        [222, 164, 48],
        Shape::Box,
        [0.08, 0.036, 0.04],
        Pattern::Spots,
        [60, 40, 20],
    ),
    kind(
        "zebra",
        [238, 238, 232],
        Shape::Box,
        [0.08, 0.036, 0.046],
        Pattern::Stripes,
        [25, 25, 25],
    ),
    kind(
        "tomato",
        [214, 44, 30],
        Shape::Sphere,
        [0.056, 0.056, 0.056],
        Pattern::Plain,
        [0, 0, 0],
    ),
    kind(
        "monkey",
        [122, 82, 46],
        Shape::Cylinder,
        [0.05, 0.05, 0.06],
        Pattern::Plain,
        [0, 0, 0],
    ),
    kind(
        "lion",
        [232, 192, 92],
        Shape::Cylinder,
        [0.056, 0.056, 0.05],
        Pattern::Plain,
        [0, 0, 0],
    ),
    kind(
        "potato",
        [168, 128, 78],
        Shape::Sphere,
        [0.054, 0.054, 0.054],
        Pattern::Spots,
        [120, 88, 50],
    ),
];

/// Receptacles that objects are put in.
pub const RECEPTACLES: [Kind; 4] = [
    kind(
        "red box",
        [186, 38, 34],
        Shape::OpenBox,
        [0.15, 0.15, 0.06],
        Pattern::Plain,
        [0, 0, 0],
    ),
    kind(
        "blue bowl",
        [40, 92, 204],
        Shape::Bowl,
        [0.16, 0.09, 0.05],
        Pattern::Plain,
        [0, 0, 0],
    ),
    kind(
        "grey bowl",
        [132, 134, 136],
        Shape::Bowl,
        [0.15, 0.085, 0.05],
        Pattern::Plain,
        [0, 0, 0],
    ),
    kind(
        "green tray",
        [58, 150, 72],
        Shape::OpenBox,
        [0.17, 0.13, 0.035],
        Pattern::Plain,
        [0, 0, 0],
    ),
];

/// The catalogue entry of an object or receptacle by name.
pub fn find_kind(name: &str) -> Option<&'static Kind> {
    OBJECTS
        .iter()
        .chain(RECEPTACLES.iter())
        .find(|k| k.name == name)
}

/// A task of one of the two families of the paper.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(tag = "family", rename_all = "snake_case")]
pub enum Task {
    /// "poke the X": approach and touch X.
    Poke {
        /// The object.
        object: String,
    },
    /// "put the X in the Y".
    Put {
        /// The object.
        object: String,
        /// The receptacle it goes in.
        receptacle: String,
    },
}

impl Task {
    /// The language label, exactly the English phrase.
    pub fn label(&self) -> String {
        match self {
            Task::Poke { object } => format!("poke the {object}"),
            Task::Put { object, receptacle } => format!("put the {object} in the {receptacle}"),
        }
    }

    /// Parses "poke the X" or "put the X in the Y" with catalogue names.
    pub fn parse(label: &str) -> Result<Task> {
        let bad = || Error::BadTask {
            label: label.to_string(),
        };
        let is_object = |n: &str| OBJECTS.iter().any(|k| k.name == n);
        let is_receptacle = |n: &str| RECEPTACLES.iter().any(|k| k.name == n);
        if let Some(object) = label.strip_prefix("poke the ") {
            return if is_object(object) {
                Ok(Task::Poke {
                    object: object.to_string(),
                })
            } else {
                Err(bad())
            };
        }
        let rest = label.strip_prefix("put the ").ok_or_else(bad)?;
        let (object, receptacle) = rest.split_once(" in the ").ok_or_else(bad)?;
        if is_object(object) && is_receptacle(receptacle) {
            Ok(Task::Put {
                object: object.to_string(),
                receptacle: receptacle.to_string(),
            })
        } else {
            Err(bad())
        }
    }

    /// The object of the task.
    pub fn object(&self) -> &str {
        match self {
            Task::Poke { object } | Task::Put { object, .. } => object,
        }
    }

    /// The receptacle of a put task.
    pub fn receptacle(&self) -> Option<&str> {
        match self {
            Task::Poke { .. } => None,
            Task::Put { receptacle, .. } => Some(receptacle),
        }
    }

    /// `poke` or `put`.
    pub fn family(&self) -> &'static str {
        match self {
            Task::Poke { .. } => "poke",
            Task::Put { .. } => "put",
        }
    }
}

/// `n` distinct tasks drawn from every feasible task, about a third of them pokes.
pub fn choose_tasks(n: usize, rng: &mut Rng) -> Vec<Task> {
    let mut pokes: Vec<Task> = OBJECTS
        .iter()
        .map(|o| Task::Poke {
            object: o.name.to_string(),
        })
        .collect();
    let mut puts: Vec<Task> = OBJECTS
        .iter()
        .flat_map(|o| {
            RECEPTACLES.iter().map(|r| Task::Put {
                object: o.name.to_string(),
                receptacle: r.name.to_string(),
            })
        })
        .collect();
    rng.shuffle(&mut pokes);
    rng.shuffle(&mut puts);
    let n = n.min(pokes.len() + puts.len());
    let n_poke = (n / 3).min(pokes.len()).max(n.saturating_sub(puts.len()));
    let mut tasks: Vec<Task> = pokes.into_iter().take(n_poke).collect();
    tasks.extend(puts.into_iter().take(n - n_poke));
    rng.shuffle(&mut tasks);
    tasks
}

/// `n` put tasks that combine an object and a receptacle each seen in `tasks` (the object in
/// any task, the receptacle in a put task) but never together there: held-out tasks whose
/// parts are all familiar, so that only a prompt can say which combination is wanted. Fewer
/// when fewer such combinations exist.
pub fn unseen_combinations(tasks: &[Task], n: usize, rng: &mut Rng) -> Vec<Task> {
    let mut objects: Vec<&str> = tasks.iter().map(Task::object).collect();
    objects.sort_unstable();
    objects.dedup();
    let mut receptacles: Vec<&str> = tasks.iter().filter_map(Task::receptacle).collect();
    receptacles.sort_unstable();
    receptacles.dedup();
    let mut candidates: Vec<Task> = objects
        .iter()
        .flat_map(|o| {
            receptacles.iter().map(move |r| Task::Put {
                object: o.to_string(),
                receptacle: r.to_string(),
            })
        })
        .filter(|t| !tasks.contains(t))
        .collect();
    rng.shuffle(&mut candidates);
    candidates.truncate(n);
    candidates
}

/// An item placed on the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Placed {
    /// Catalogue name.
    pub name: String,
    /// The shape.
    pub shape: Shape,
    /// The pattern.
    pub pattern: Pattern,
    /// Base colour, sRGB.
    pub colour: [u8; 3],
    /// Colour of the pattern, sRGB.
    pub second_colour: [u8; 3],
    /// Metres (see [`Shape`]).
    pub size: [f64; 3],
    /// Centre of the footprint on the table, base frame (z = 0 is the table top).
    pub position: [f64; 3],
    /// Rotation about the vertical axis, radians.
    pub yaw: f64,
}

impl Placed {
    fn new(k: &Kind, x: f64, y: f64, yaw: f64) -> Placed {
        Placed {
            name: k.name.to_string(),
            shape: k.shape,
            pattern: k.pattern,
            colour: k.colour,
            second_colour: k.second_colour,
            size: k.size,
            position: [x, y, 0.0],
            yaw,
        }
    }

    /// Radius of the footprint's bounding circle.
    pub fn radius(&self) -> f64 {
        match self.shape {
            Shape::Box | Shape::OpenBox => 0.5 * self.size[0].hypot(self.size[1]),
            Shape::Cylinder | Shape::Sphere | Shape::Bowl => 0.5 * self.size[0],
        }
    }

    /// Height of the top above the table.
    pub fn height(&self) -> f64 {
        match self.shape {
            Shape::Sphere => self.size[0],
            _ => self.size[2],
        }
    }

    /// Width across the gripper's fingers when grasped along the item's short side.
    pub fn grasp_width(&self) -> f64 {
        match self.shape {
            Shape::Box | Shape::OpenBox => self.size[1].min(self.size[0]),
            _ => self.size[0],
        }
    }
}

/// A table with its items and the task demonstrated on it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// The task demonstrated.
    pub task: Task,
    /// The objects.
    pub objects: Vec<Placed>,
    /// The receptacles.
    pub receptacles: Vec<Placed>,
}

/// The area of the table the items stand on: x range, base frame, metres.
pub const WORKSPACE_X: (f64, f64) = (0.36, 0.70);
/// y range of the area, base frame, metres.
pub const WORKSPACE_Y: (f64, f64) = (-0.27, 0.27);

impl Scene {
    /// A random scene for `task`: the task's object and receptacle plus distractors, three to
    /// five objects and two or three receptacles in all, none overlapping.
    pub fn random(task: &Task, rng: &mut Rng) -> Result<Scene> {
        let object = find_kind(task.object()).ok_or_else(|| Error::BadTask {
            label: task.label(),
        })?;
        let mut objects = vec![object];
        let mut others: Vec<&Kind> = OBJECTS.iter().filter(|k| k.name != object.name).collect();
        rng.shuffle(&mut others);
        objects.extend(others.into_iter().take(2 + rng.below(3)));

        let mut receptacles: Vec<&Kind> = Vec::new();
        if let Some(r) = task.receptacle() {
            receptacles.push(find_kind(r).ok_or_else(|| Error::BadTask {
                label: task.label(),
            })?);
        }
        let mut others: Vec<&Kind> = RECEPTACLES
            .iter()
            .filter(|k| !receptacles.iter().any(|r| r.name == k.name))
            .collect();
        rng.shuffle(&mut others);
        let want = 2 + rng.below(2);
        let missing = want.saturating_sub(receptacles.len());
        receptacles.extend(others.into_iter().take(missing));

        // Receptacles first (they are large), then objects; rejection sampling with a fixed
        // number of tries, so a scene never loops forever. The first items of each list are
        // the task's and must be placed; distractors that find no room are dropped.
        for _attempt in 0..50 {
            let mut placed: Vec<Placed> = Vec::new();
            let mut ok = true;
            let mut n_receptacles = 0;
            for (i, k) in receptacles.iter().chain(objects.iter()).enumerate() {
                let required = i == 0 || i == receptacles.len();
                let mut spot = None;
                for _ in 0..60 {
                    let r = k.size[0].hypot(k.size[1]) * 0.5;
                    let x = rng.range(WORKSPACE_X.0 + r * 0.5, WORKSPACE_X.1 - r * 0.5);
                    let y = rng.range(WORKSPACE_Y.0 + r * 0.5, WORKSPACE_Y.1 - r * 0.5);
                    let yaw = rng.range(-0.6, 0.6);
                    let candidate = Placed::new(k, x, y, yaw);
                    let clear = placed.iter().all(|p| {
                        let d = (p.position[0] - x).hypot(p.position[1] - y);
                        d > p.radius() + candidate.radius() + 0.035
                    });
                    if clear {
                        spot = Some(candidate);
                        break;
                    }
                }
                match spot {
                    Some(p) => {
                        if i < receptacles.len() {
                            n_receptacles += 1;
                        }
                        placed.push(p);
                    }
                    None if required => {
                        ok = false;
                        break;
                    }
                    None => {}
                }
            }
            if ok && n_receptacles >= 2 && placed.len() >= n_receptacles + 3 {
                let objects = placed.split_off(n_receptacles);
                return Ok(Scene {
                    task: task.clone(),
                    objects,
                    receptacles: placed,
                });
            }
        }
        Err(Error::NoRoom { task: task.label() })
    }

    /// The task's object.
    pub fn target(&self) -> Option<&Placed> {
        self.objects.iter().find(|o| o.name == self.task.object())
    }

    /// The task's receptacle (put tasks).
    pub fn target_receptacle(&self) -> Option<&Placed> {
        let name = self.task.receptacle()?;
        self.receptacles.iter().find(|r| r.name == name)
    }

    /// Whether the task names items that are in the scene.
    pub fn task_is_feasible(&self) -> bool {
        self.target().is_some()
            && (self.task.receptacle().is_none() || self.target_receptacle().is_some())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_parse_back() {
        for t in choose_tasks(40, &mut Rng::pcg32(3, 0)) {
            assert_eq!(Task::parse(&t.label()).unwrap(), t);
        }
        assert!(Task::parse("put the hippo in the fridge").is_err());
        assert!(Task::parse("poke the").is_err());
    }

    #[test]
    fn scenes_hold_the_task_and_more_than_one_option() {
        let mut rng = Rng::pcg32(11, 0);
        for t in choose_tasks(12, &mut rng) {
            let s = Scene::random(&t, &mut rng).unwrap();
            assert!(s.task_is_feasible());
            assert!(s.objects.len() >= 3 && s.receptacles.len() >= 2, "{s:?}");
            let all: Vec<&Placed> = s.objects.iter().chain(&s.receptacles).collect();
            for (i, a) in all.iter().enumerate() {
                for b in &all[i + 1..] {
                    let d = (a.position[0] - b.position[0]).hypot(a.position[1] - b.position[1]);
                    assert!(
                        d > a.radius() + b.radius(),
                        "{} and {} overlap",
                        a.name,
                        b.name
                    );
                }
            }
        }
    }

    #[test]
    fn unseen_combinations_reuse_seen_parts_only() {
        let tasks = choose_tasks(6, &mut Rng::pcg32(22, 0));
        let held = unseen_combinations(&tasks, 2, &mut Rng::pcg32(1, 0));
        assert_eq!(held.len(), 2);
        for t in &held {
            assert!(!tasks.contains(t), "{} is a training task", t.label());
            assert!(tasks.iter().any(|s| s.object() == t.object()));
            assert!(tasks.iter().any(|s| s.receptacle() == t.receptacle()));
        }
        assert_ne!(held[0], held[1]);
        // Without a put task there is no receptacle to recombine.
        let pokes = vec![Task::Poke {
            object: "hippo".into(),
        }];
        assert!(unseen_combinations(&pokes, 3, &mut Rng::pcg32(1, 0)).is_empty());
    }

    #[test]
    fn chosen_tasks_are_distinct_and_mixed() {
        let tasks = choose_tasks(9, &mut Rng::pcg32(5, 0));
        let mut sorted = tasks.clone();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), 9);
        let pokes = tasks.iter().filter(|t| t.family() == "poke").count();
        assert_eq!(pokes, 3);
    }
}
