//! Choosing which visible cells get the model's time this cycle.
//!
//! On two CPU cores the model manages a few hundred patches a second, far fewer than the
//! cells a frame shows. Candidates are ranked by tier — never observed, then uncertain or
//! stale, then the rest — and by distance within a tier, and the best `budget` are kept.
//! Observed cells drop a tier once fused, so coverage spreads instead of revisiting the
//! nearest cells every frame. The map reports what it knows of a cell ([`CellFacts`]); the
//! tier is decided here.

use terraspec_map::terrain_map::CellFacts;
use crate::patches::projection::Candidate;

/// Priority tier of a candidate; lower runs first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Tier {
    /// The cell holds no observation.
    Unobserved = 0,
    /// Friction std above the uncertainty limit, or not observed for longer than the
    /// staleness age.
    UncertainOrStale = 1,
    /// Everything else.
    Refresh = 2,
}

impl Tier {
    /// The tier of a cell the map describes by `facts` (`None`: outside the map's window):
    /// uncertain when its friction std exceeds `uncertain_std`, stale when its newest
    /// observation is older than `stale_after_ns`.
    pub fn of(facts: Option<CellFacts>, stale_after_ns: u64, uncertain_std: f32) -> Tier {
        match facts {
            None => Tier::Refresh,
            Some(f) if f.observations == 0 => Tier::Unobserved,
            Some(f) if f.age_ns > stale_after_ns || f.friction_std > uncertain_std => Tier::UncertainOrStale,
            Some(_) => Tier::Refresh,
        }
    }
}

/// Ranks candidates with scratch buffers that are reused, so a warmed-up cycle does not
/// allocate.
#[derive(Debug, Default)]
pub struct Scheduler {
    keyed: Vec<((u32, u32), usize)>,
    chosen: Vec<Candidate>,
}

impl Scheduler {
    /// Keeps the `budget` best candidates of `candidates` (in place, best first).
    pub fn select(
        &mut self,
        candidates: &mut Vec<Candidate>,
        budget: usize,
        mut tier_of: impl FnMut(&Candidate) -> Tier,
    ) {
        // Distance in millimetres breaks ties within a tier; tiers are computed once per
        // candidate, since the closure may look state up.
        let key = |c: &Candidate, tier: Tier| (tier as u32, (c.range * 1000.0) as u32);
        self.keyed.clear();
        self.keyed.extend(candidates.iter().enumerate().map(|(i, c)| (key(c, tier_of(c)), i)));
        self.keyed.sort_unstable();
        self.keyed.truncate(budget);
        self.chosen.clear();
        self.chosen.extend(self.keyed.iter().map(|&(_, i)| candidates[i]));
        std::mem::swap(candidates, &mut self.chosen);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(x: i64, range: f32) -> Candidate {
        Candidate { cell: (x, 0), quad: [[0.0; 2]; 4], quality: 1.0, range }
    }

    #[test]
    fn unobserved_first_then_uncertain_then_nearest() {
        let mut c = vec![cand(0, 1.0), cand(1, 5.0), cand(2, 2.0), cand(3, 0.5), cand(4, 3.0)];
        let tiers = [Tier::Refresh, Tier::Unobserved, Tier::UncertainOrStale, Tier::Refresh, Tier::Unobserved];
        Scheduler::default().select(&mut c, 4, |k| tiers[k.cell.0 as usize]);
        let order: Vec<i64> = c.iter().map(|k| k.cell.0).collect();
        assert_eq!(order, vec![4, 1, 2, 3]);
    }

    #[test]
    fn tiers_follow_the_facts() {
        let seen = CellFacts { observations: 3, age_ns: 1_000, friction_std: 0.05 };
        let tier = |facts| Tier::of(facts, 2_000, 0.1);
        assert_eq!(tier(None), Tier::Refresh, "outside the window");
        assert_eq!(tier(Some(CellFacts { observations: 0, friction_std: f32::INFINITY, ..seen })), Tier::Unobserved);
        assert_eq!(tier(Some(seen)), Tier::Refresh);
        assert_eq!(tier(Some(CellFacts { age_ns: 2_001, ..seen })), Tier::UncertainOrStale, "stale");
        assert_eq!(tier(Some(CellFacts { friction_std: 0.11, ..seen })), Tier::UncertainOrStale, "uncertain");
    }

    #[test]
    fn budget_larger_than_candidates_keeps_all() {
        let mut c = vec![cand(0, 1.0), cand(1, 2.0)];
        Scheduler::default().select(&mut c, 10, |_| Tier::Refresh);
        assert_eq!(c.len(), 2);
    }
}
