//! Messages lost before the daemon read them: the gaps in each writer's count.
//!
//! iceoryx2 with safe overflow replaces a subscriber's oldest waiting sample when its
//! buffer is full, and tells nobody. terraspec's writers number what they send (poses and
//! contact samples carry a `sequence`, from 1), so a jump from n to n + k in one writer's
//! count means k − 1 messages were overwritten before intake took them. Writers are told
//! apart by their iceoryx2 publisher, not by anything a message claims. Losses count from
//! the first message read from a writer: what it sent before (a daemon that started after
//! it, or a buffer that overflowed before that first read) is not known to be lost.

/// Writers followed at once; the one heard longest ago makes room for a new one (the
/// pose and contact services allow 2 and 4 publishers).
const WRITERS: usize = 8;

/// The last count seen from each recent writer.
#[derive(Debug, Default)]
pub struct SequenceGaps {
    /// (publisher id, last sequence, last heard as a tick of `heard`).
    writers: Vec<(u128, u32, u64)>,
    heard: u64,
}

impl SequenceGaps {
    /// How many messages `writer` sent between its last one and this one, numbered
    /// `sequence`, that never arrived. Unnumbered messages (0), a writer's first, and a
    /// count that went back (a restarted writer) lose nothing.
    pub fn lost(&mut self, writer: u128, sequence: u32) -> u64 {
        self.heard += 1;
        if sequence == 0 {
            return 0;
        }
        let heard = self.heard;
        if let Some(entry) = self.writers.iter_mut().find(|(id, _, _)| *id == writer) {
            let last = entry.1;
            *entry = (writer, sequence, heard);
            return u64::from(sequence.saturating_sub(last).saturating_sub(1));
        }
        if self.writers.len() == WRITERS {
            let oldest = (0..WRITERS).min_by_key(|&i| self.writers[i].2).unwrap_or(0);
            self.writers.swap_remove(oldest);
        }
        self.writers.push((writer, sequence, heard));
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_are_counted_per_writer() {
        let mut gaps = SequenceGaps::default();
        assert_eq!(gaps.lost(1, 1), 0);
        assert_eq!(gaps.lost(2, 40), 0, "a writer's first message loses nothing");
        assert_eq!(gaps.lost(1, 2), 0);
        assert_eq!(gaps.lost(1, 10), 7);
        assert_eq!(gaps.lost(2, 41), 0, "the other writer's count is its own");
        assert_eq!(gaps.lost(1, 3), 0, "a restarted writer starts again");
        assert_eq!(gaps.lost(1, 5), 1);
        assert_eq!(gaps.lost(1, 0), 0, "unnumbered");
        assert_eq!(gaps.lost(1, 6), 0, "an unnumbered message leaves the count alone");
    }

    #[test]
    fn many_writers_keep_the_table_bounded() {
        let mut gaps = SequenceGaps::default();
        for writer in 0..100u128 {
            assert_eq!(gaps.lost(writer, 1), 0);
        }
        assert_eq!(gaps.writers.len(), WRITERS);
        assert_eq!(gaps.lost(99, 3), 1, "the newest writers are still followed");
    }
}
