//! The URDF's kinematic tree: links and joints indexed, the one root, and the tool link chosen
//! (given, or the one tip of a tree whose moving joints lie on one root-to-leaf path).

use std::collections::HashMap;

use super::super::ModelError;
use super::structure;

/// The URDF's links and joints as a tree rooted at `root`.
pub(super) struct Tree<'a> {
    pub(super) links: HashMap<&'a str, &'a urdf_rs::Link>,
    /// The joint whose child a link is, by link name (none for the root).
    pub(super) parent_of: HashMap<&'a str, &'a urdf_rs::Joint>,
    /// The joints whose parent a link is, by link name, in document order.
    pub(super) children: HashMap<&'a str, Vec<&'a urdf_rs::Joint>>,
    pub(super) root: &'a str,
    /// Link names in document order.
    order: Vec<&'a str>,
}

/// Whether a joint moves (anything but `fixed`).
pub(super) fn moves(j: &urdf_rs::Joint) -> bool {
    !matches!(j.joint_type, urdf_rs::JointType::Fixed)
}

impl<'a> Tree<'a> {
    /// Index the URDF; refuses duplicate names, undefined links, a link with two parents,
    /// several roots (naming them) and loops (naming the links on them).
    pub(super) fn new(robot: &'a urdf_rs::Robot) -> Result<Self, ModelError> {
        let mut links: HashMap<&str, &urdf_rs::Link> = HashMap::new();
        for l in &robot.links {
            if links.insert(l.name.as_str(), l).is_some() {
                return Err(structure(format!("link {} is defined twice", l.name)));
            }
        }
        if links.is_empty() {
            return Err(structure("the URDF has no links".to_string()));
        }
        let mut parent_of: HashMap<&str, &urdf_rs::Joint> = HashMap::new();
        let mut children: HashMap<&str, Vec<&urdf_rs::Joint>> = HashMap::new();
        let mut joint_seen: HashMap<&str, ()> = HashMap::new();
        for j in &robot.joints {
            if joint_seen.insert(j.name.as_str(), ()).is_some() {
                return Err(structure(format!("joint {} is defined twice", j.name)));
            }
            for (role, l) in [("parent", &j.parent.link), ("child", &j.child.link)] {
                if !links.contains_key(l.as_str()) {
                    return Err(structure(format!(
                        "joint {}: {role} link {l} is not defined",
                        j.name
                    )));
                }
            }
            if j.parent.link == j.child.link {
                return Err(structure(format!(
                    "joint {}: link {} is its own parent (joint loop)",
                    j.name, j.child.link
                )));
            }
            if let Some(other) = parent_of.insert(j.child.link.as_str(), j) {
                return Err(structure(format!(
                    "link {} has two parent joints ({} and {}): joint loop or not a tree",
                    j.child.link, other.name, j.name
                )));
            }
            children.entry(j.parent.link.as_str()).or_default().push(j);
        }
        let order: Vec<&str> = robot.links.iter().map(|l| l.name.as_str()).collect();
        let roots: Vec<&str> = order
            .iter()
            .copied()
            .filter(|n| !parent_of.contains_key(n))
            .collect();
        let root = match roots.as_slice() {
            [r] => *r,
            [] => {
                return Err(structure(
                    "no root link: the joints form a loop".to_string(),
                ));
            }
            many => {
                return Err(structure(format!(
                    "several root links ({}): the URDF is not one connected tree",
                    many.join(", ")
                )));
            }
        };
        let t = Self {
            links,
            parent_of,
            children,
            root,
            order,
        };
        t.check_connected()?;
        Ok(t)
    }

    /// Every link is reached from the root; with one parent per link and one root, a link
    /// that is not sits on a loop.
    fn check_connected(&self) -> Result<(), ModelError> {
        let mut seen: HashMap<&str, ()> = HashMap::new();
        let mut stack = vec![self.root];
        while let Some(l) = stack.pop() {
            if seen.insert(l, ()).is_some() {
                continue;
            }
            for j in self.children.get(l).into_iter().flatten() {
                stack.push(j.child.link.as_str());
            }
        }
        if seen.len() == self.order.len() {
            return Ok(());
        }
        let off: Vec<&str> = self
            .order
            .iter()
            .copied()
            .filter(|n| !seen.contains_key(n))
            .collect();
        Err(structure(format!(
            "links not connected to the root {} (joint loop): {}",
            self.root,
            off.join(", ")
        )))
    }

    /// The joints from the root to `link`, root first.
    pub(super) fn path_to(&self, link: &str) -> Vec<&'a urdf_rs::Joint> {
        let mut path = Vec::new();
        let mut cur = link;
        // At most one joint per link: the tree is checked, the bound is a guard.
        while let Some(j) = self.parent_of.get(cur) {
            if path.len() > self.order.len() {
                break;
            }
            path.push(*j);
            cur = j.parent.link.as_str();
        }
        path.reverse();
        path
    }

    /// Leaves (links without child joints) in document order.
    fn leaves(&self) -> Vec<&'a str> {
        self.order
            .iter()
            .copied()
            .filter(|l| self.children.get(l).is_none_or(|c| c.is_empty()))
            .collect()
    }

    /// The links from the root, parents before children, and the number of moving joints on
    /// each link's root path. One pass: a tree of any size costs its size.
    fn moving_depths(&self) -> (Vec<&'a str>, HashMap<&'a str, usize>) {
        let mut bfs = vec![self.root];
        let mut depth = HashMap::from([(self.root, 0usize)]);
        let mut k = 0;
        while let Some(&l) = bfs.get(k) {
            k += 1;
            let d = depth[l];
            for j in self.children.get(l).into_iter().flatten() {
                let c = j.child.link.as_str();
                depth.insert(c, d + usize::from(moves(j)));
                bfs.push(c);
            }
        }
        (bfs, depth)
    }

    /// Leaves reached through at least one moving joint: where a tool could be.
    pub(super) fn candidate_tips(&self) -> Vec<&'a str> {
        let (_, depth) = self.moving_depths();
        self.leaves()
            .into_iter()
            .filter(|l| depth.get(l).is_some_and(|d| *d > 0))
            .collect()
    }

    /// The tool link: `tool` if it is a link, else the tree's one tip. The tip: when every
    /// moving joint lies on one root-to-leaf path, the deepest link common to all such paths
    /// (fixed leaves elsewhere are merged); otherwise an error listing the candidate tips.
    pub(super) fn tool_link(&self, tool: Option<&str>) -> Result<&'a str, ModelError> {
        if let Some(name) = tool {
            return match self.links.get_key_value(name) {
                Some((k, _)) => Ok(*k),
                None => Err(structure(format!(
                    "tool link {name} is not a link of the URDF (candidate tips: {})",
                    self.candidate_tips().join(", ")
                ))),
            };
        }
        let n_moving = self.parent_of.values().filter(|j| moves(j)).count();
        if n_moving == 0 {
            return Err(structure("the URDF has no moving joints".to_string()));
        }
        let (bfs, depth) = self.moving_depths();
        // Leaves whose path holds every moving joint, counted per subtree (children first).
        let mut full: HashMap<&str, usize> = HashMap::new();
        for l in self.leaves() {
            if depth.get(l) == Some(&n_moving) {
                full.insert(l, 1);
            }
        }
        let total = full.values().sum::<usize>();
        if total == 0 {
            return Err(structure(format!(
                "the tree has several candidate tool links ({}): choose one with --tool or \
                 [model] tool_link",
                self.candidate_tips().join(", ")
            )));
        }
        for l in bfs.iter().rev() {
            if let Some(j) = self.parent_of.get(l) {
                let c = full.get(l).copied().unwrap_or(0);
                *full.entry(j.parent.link.as_str()).or_insert(0) += c;
            }
        }
        // Descend from the root while one child's subtree holds them all.
        let mut tip = self.root;
        while let Some(j) = self
            .children
            .get(tip)
            .into_iter()
            .flatten()
            .find(|j| full.get(j.child.link.as_str()) == Some(&total))
        {
            tip = j.child.link.as_str();
        }
        Ok(tip)
    }
}
