//! A set of window slots as a bit set: insertion and removal in constant time, iteration in
//! ascending slot order (so what is read per slot is read in storage order, which the
//! memory prefetchers follow).

/// Slots below a fixed count.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SlotSet {
    words: Vec<u64>,
    len: usize,
}

impl SlotSet {
    /// An empty set of slots below `slots`.
    pub fn new(slots: usize) -> SlotSet {
        SlotSet { words: vec![0; slots.div_ceil(64)], len: 0 }
    }

    /// Slots in the set.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Adds `slot`.
    pub fn insert(&mut self, slot: usize) {
        let (word, bit) = (slot / 64, 1u64 << (slot % 64));
        self.len += usize::from(self.words[word] & bit == 0);
        self.words[word] |= bit;
    }

    /// Removes `slot`.
    pub fn remove(&mut self, slot: usize) {
        let (word, bit) = (slot / 64, 1u64 << (slot % 64));
        self.len -= usize::from(self.words[word] & bit != 0);
        self.words[word] &= !bit;
    }

    /// Empties the set.
    pub fn clear(&mut self) {
        self.words.fill(0);
        self.len = 0;
    }

    /// The slots, ascending.
    pub fn iter(&self) -> impl Iterator<Item = usize> + '_ {
        self.from(0)
    }

    /// The slots from `start` on, ascending.
    pub fn from(&self, start: usize) -> impl Iterator<Item = usize> + '_ {
        let first = start / 64;
        let head = self.words.get(first).map_or(0, |w| w & (u64::MAX << (start % 64)));
        std::iter::once((first, head)).chain(self.words.iter().copied().enumerate().skip(first + 1)).flat_map(
            |(i, mut word)| {
                std::iter::from_fn(move || {
                    (word != 0).then(|| {
                        let bit = word.trailing_zeros() as usize;
                        word &= word - 1;
                        i * 64 + bit
                    })
                })
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_set_holds_what_was_inserted_and_not_removed_in_ascending_order() {
        let mut set = SlotSet::new(200);
        for slot in [5, 199, 64, 63, 0, 128, 64] {
            set.insert(slot);
        }
        set.remove(128);
        set.remove(7);
        assert_eq!(set.len(), 5);
        assert_eq!(set.iter().collect::<Vec<_>>(), [0, 5, 63, 64, 199]);
        assert_eq!(set.from(6).collect::<Vec<_>>(), [63, 64, 199]);
        assert_eq!(set.from(64).collect::<Vec<_>>(), [64, 199]);
        assert_eq!(set.from(200).count(), 0);
        set.clear();
        assert!(set.is_empty() && set.iter().next().is_none());
    }
}
