//! What the fleet demo scores the robots' final maps by, against the synthetic world's truth:
//! per ordered pair of robots, on the cells only the first saw, the second's class accuracy
//! against the first's and how often the second's map holds the first's class, condition
//! and friction; and the ice one robot's wheels measured, on the maps of robots whose wheels
//! never drove it.

use std::collections::HashMap;

use serde::Serialize;

use terraspec_eval::{MapCopy, TruthGrid};
use terraspec_ipc::map::{provenance, Cell, NO_CLASS, NO_CONDITION};
use terraspec_ipc::truth::{condition, TruthCell};

/// A told robot's friction within this of the teller's counts as carrying its word.
const FRICTION_AGREES: f32 = 0.02;

/// One ordered pair of robots on the cells only the first saw.
#[derive(Debug, Serialize)]
pub struct PairScore {
    /// The robot that saw the cells.
    pub saw: String,
    /// The robot told of them.
    pub told: String,
    /// Cells only `saw` saw, with a truth class.
    pub cells: usize,
    /// `saw`'s class accuracy on them.
    pub saw_accuracy: f64,
    /// `told`'s.
    pub told_accuracy: f64,
    /// The share of them on which `told`'s map holds `saw`'s class.
    pub told_class_agrees: f64,
    /// The share on which it holds `saw`'s condition.
    pub told_condition_agrees: f64,
    /// The share on which its friction is within 0.02 of `saw`'s.
    pub told_friction_agrees: f64,
}

/// The ice one robot's wheels measured, on the other robots' maps.
#[derive(Debug, Default, Serialize)]
pub struct IceReach {
    /// (measuring robot, other robot) cells: icy in the truth, measured by the first
    /// robot's wheels, in the second's window and never driven by its wheels.
    pub cells: usize,
    /// The share of them the other robot's map holds as icy with measured evidence behind
    /// its friction (which only another robot's wheels can have given it).
    pub reached: Option<f64>,
}

/// The robots' final maps, each with its cells by world cell.
pub struct FinalMaps<'a> {
    maps: Vec<&'a MapCopy>,
    by_world: Vec<HashMap<(i64, i64), usize>>,
}

impl<'a> FinalMaps<'a> {
    /// Indexes `maps` (one per robot, in robot order).
    pub fn new(maps: Vec<&'a MapCopy>) -> Self {
        let by_world = maps.iter().map(|m| (0..m.cells.len()).map(|i| (m.world_cell(i), i)).collect()).collect();
        FinalMaps { maps, by_world }
    }

    /// Robot `r`'s cell at world cell `world`, if its window holds it.
    fn cell(&self, r: usize, world: (i64, i64)) -> Option<&'a Cell> {
        let maps = &self.maps;
        self.by_world[r].get(&world).map(|&i| &maps[r].cells[i])
    }

    /// The truth at robot `r`'s cell `i`.
    fn truth<'t>(&self, r: usize, i: usize, truth: &'t TruthGrid) -> Option<&'t TruthCell> {
        let (x, y) = self.maps[r].header.cell_centre(i);
        truth.header.cell_index(x, y).and_then(|k| truth.cells.get(k))
    }

    /// Every ordered pair's score on the cells only its first robot saw (no third robot
    /// saw them either), robots named `names`.
    pub fn pairs(&self, truth: &TruthGrid, names: &[String]) -> Vec<PairScore> {
        let n = self.maps.len();
        let seen = |c: &Cell| c.provenance & provenance::SEEN != 0;
        let mut out = Vec::new();
        for a in 0..n {
            for b in (0..n).filter(|&b| b != a) {
                let (mut cells, mut right_a, mut right_b) = (0, 0, 0);
                let (mut class, mut cond, mut friction) = (0, 0, 0);
                for (i, cb) in self.maps[b].cells.iter().enumerate() {
                    let world = self.maps[b].world_cell(i);
                    let remote_only = cb.provenance & provenance::REMOTE != 0 && !seen(cb);
                    let Some(ca) = self.cell(a, world).filter(|ca| remote_only && seen(ca)) else { continue };
                    let others_saw =
                        (0..n).filter(|c| *c != a && *c != b).any(|c| self.cell(c, world).is_some_and(seen));
                    let Some(t) = self.truth(b, i, truth).filter(|t| t.class_id != NO_CLASS) else { continue };
                    if others_saw || cb.class_id == NO_CLASS {
                        continue;
                    }
                    cells += 1;
                    right_a += usize::from(ca.class_id == t.class_id);
                    right_b += usize::from(cb.class_id == t.class_id);
                    class += usize::from(cb.class_id == ca.class_id);
                    cond += usize::from(cb.condition_id == ca.condition_id);
                    friction += usize::from((cb.friction_mean - ca.friction_mean).abs() <= FRICTION_AGREES);
                }
                if cells > 0 {
                    let share = |k: usize| k as f64 / cells as f64;
                    out.push(PairScore {
                        saw: names[a].clone(),
                        told: names[b].clone(),
                        cells,
                        saw_accuracy: share(right_a),
                        told_accuracy: share(right_b),
                        told_class_agrees: share(class),
                        told_condition_agrees: share(cond),
                        told_friction_agrees: share(friction),
                    });
                }
            }
        }
        out
    }

    /// The ice each robot's wheels measured, on the maps of the robots whose wheels never
    /// drove it (robots alone hold none of it: their friction there is the model's).
    pub fn ice(&self, truth: &TruthGrid) -> IceReach {
        let measured = |c: &Cell| c.provenance & provenance::MEASURED != 0;
        let (mut cells, mut reached) = (0, 0);
        for a in 0..self.maps.len() {
            for (i, _) in self.maps[a].cells.iter().enumerate().filter(|(_, c)| measured(c)) {
                if self.truth(a, i, truth).is_none_or(|t| t.condition != condition::ICY) {
                    continue;
                }
                let world = self.maps[a].world_cell(i);
                for b in (0..self.maps.len()).filter(|&b| b != a) {
                    let Some(cb) = self.cell(b, world).filter(|cb| !measured(cb)) else { continue };
                    cells += 1;
                    let icy = cb.condition_id != NO_CONDITION
                        && self.maps[b].header.condition_name(cb.condition_id.into()) == "icy";
                    reached += usize::from(icy && cb.measured_evidence > 0.0);
                }
            }
        }
        IceReach { cells, reached: (cells > 0).then(|| reached as f64 / cells as f64) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use terraspec_ipc::encode_name;
    use terraspec_ipc::map::MapHeader;
    use terraspec_ipc::truth::TruthHeader;

    const ICY: u8 = 2;

    /// A 4 × 1 map at 1 m cells from the origin, conditions dry, wet, icy.
    fn map(cells: [Cell; 4]) -> MapCopy {
        let mut header = MapHeader { resolution: 1.0, width: 4, height: 1, condition_count: 3, ..Default::default() };
        for (slot, name) in header.condition_names.iter_mut().zip(["dry", "wet", "icy"]) {
            *slot = encode_name(name);
        }
        MapCopy { header, cells: cells.to_vec(), spectra: None }
    }

    fn cell(provenance: u8, class_id: u8, condition_id: u8, friction: f32) -> Cell {
        Cell { provenance, class_id, condition_id, friction_mean: friction, ..Cell::UNOBSERVED }
    }

    fn truth() -> TruthGrid {
        let header = TruthHeader { resolution: 1.0, width: 4, height: 1, ..Default::default() };
        let at = |class_id, condition| TruthCell { class_id, condition, friction: 0.5, ..Default::default() };
        TruthGrid { header, cells: vec![at(1, 0), at(2, 0), at(3, 0), at(0, condition::ICY)] }
    }

    #[test]
    fn pairs_count_only_what_one_robot_saw_and_how_the_told_map_holds_it() {
        let (seen, remote) = (provenance::SEEN, provenance::REMOTE);
        let none = Cell::UNOBSERVED;
        let a = map([cell(seen, 1, 0, 0.5), cell(seen, 2, 1, 0.4), cell(seen, 3, 0, 0.6), none]);
        // B holds A's word on cell 0, another class on cell 1 (friction off by 0.1); cell 2 C
        // saw too, so it is nobody's alone.
        let b = map([cell(remote, 1, 0, 0.51), cell(remote, 3, 1, 0.5), cell(remote, 3, 0, 0.6), none]);
        let c = map([none, none, cell(seen, 3, 0, 0.6), none]);
        let finals = FinalMaps::new(vec![&a, &b, &c]);
        let names: Vec<String> = ["a", "b", "c"].map(String::from).to_vec();
        let pairs = finals.pairs(&truth(), &names);
        assert_eq!(pairs.len(), 1, "{pairs:?}");
        let p = &pairs[0];
        assert_eq!((p.saw.as_str(), p.told.as_str(), p.cells), ("a", "b", 2));
        assert_eq!((p.saw_accuracy, p.told_accuracy), (1.0, 0.5));
        assert_eq!((p.told_class_agrees, p.told_condition_agrees, p.told_friction_agrees), (0.5, 1.0, 0.5));
    }

    #[test]
    fn ice_reaches_a_robot_only_with_measured_evidence_behind_its_friction() {
        let none = Cell::UNOBSERVED;
        let measured_ice = cell(provenance::MEASURED, 0, ICY, 0.1);
        let a = map([none, none, none, measured_ice]);
        // B holds it as icy from A's wheels; C as icy from its own camera only.
        let b = map([none, none, none, Cell { measured_evidence: 1.0, ..cell(provenance::REMOTE, 0, ICY, 0.1) }]);
        let c = map([none, none, none, cell(provenance::SEEN, 0, ICY, 0.1)]);
        let ice = FinalMaps::new(vec![&a, &b, &c]).ice(&truth());
        assert_eq!((ice.cells, ice.reached), (2, Some(0.5)));
        let alone = FinalMaps::new(vec![&a, &c]).ice(&truth());
        assert_eq!((alone.cells, alone.reached), (1, Some(0.0)));
    }
}
