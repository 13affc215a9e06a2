//! The rolling map window: a fixed `width × height` block of world cells centred on the
//! robot, stored in a circular buffer so moving the window touches only the cells that
//! leave it.
//!
//! World cell `(gx, gy)` (integer cell coordinates, `gx = floor(x / resolution)`) lives in
//! storage slot `(gy mod height) * width + (gx mod width)` for as long as it is inside the
//! window. Cells that stay keep their slot and state; slots of cells that leave are
//! reported for clearing and are reused by the cells that enter.

/// Index mapping and movement of the window; the cell data lives with the owner.
#[derive(Debug, Clone, PartialEq)]
pub struct Window {
    resolution: f64,
    width: i64,
    height: i64,
    /// World cell coordinates of the window's lower-left cell.
    origin: (i64, i64),
}

impl Window {
    /// A window of `width × height` cells whose lower-left cell is `origin`.
    pub fn new(resolution: f64, width: u32, height: u32, origin: (i64, i64)) -> Window {
        Window { resolution, width: i64::from(width), height: i64::from(height), origin }
    }

    /// Cell edge (m).
    pub fn resolution(&self) -> f64 {
        self.resolution
    }

    /// Cells along x.
    pub fn width(&self) -> usize {
        self.width as usize
    }

    /// Cells along y.
    pub fn height(&self) -> usize {
        self.height as usize
    }

    /// Number of cells.
    pub fn len(&self) -> usize {
        (self.width * self.height) as usize
    }

    /// True for a window of no cells (never, once validated).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// World cell coordinates of the lower-left cell.
    pub fn origin(&self) -> (i64, i64) {
        self.origin
    }

    /// Map-frame coordinates of the lower-left corner (m).
    pub fn origin_m(&self) -> (f64, f64) {
        (self.origin.0 as f64 * self.resolution, self.origin.1 as f64 * self.resolution)
    }

    /// The world cell holding map-frame point (x, y). Coordinates beyond `i64`'s range (or
    /// NaN) saturate; intake bounds poses long before that.
    pub fn world_cell(&self, x: f64, y: f64) -> (i64, i64) {
        ((x / self.resolution).floor() as i64, (y / self.resolution).floor() as i64)
    }

    /// True when world cell `c` is inside the window.
    pub fn contains(&self, c: (i64, i64)) -> bool {
        let inside = |v: i64, start: i64, size: i64| v.checked_sub(start).is_some_and(|d| (0..size).contains(&d));
        inside(c.0, self.origin.0, self.width) && inside(c.1, self.origin.1, self.height)
    }

    /// Storage slot of world cell `c`, `None` outside the window.
    pub fn slot(&self, c: (i64, i64)) -> Option<usize> {
        self.contains(c).then(|| (c.1.rem_euclid(self.height) * self.width + c.0.rem_euclid(self.width)) as usize)
    }

    /// The world cell stored at `slot` (the inverse of [`Self::slot`]).
    pub fn world_of_slot(&self, slot: usize) -> (i64, i64) {
        let (sx, sy) = (slot as i64 % self.width, slot as i64 / self.width);
        (
            self.origin.0 + (sx - self.origin.0).rem_euclid(self.width),
            self.origin.1 + (sy - self.origin.1).rem_euclid(self.height),
        )
    }

    /// Map-frame centre of world cell `c` (m).
    pub fn cell_centre(&self, c: (i64, i64)) -> (f64, f64) {
        ((c.0 as f64 + 0.5) * self.resolution, (c.1 as f64 + 0.5) * self.resolution)
    }

    /// The origin that centres the window on map-frame point (x, y).
    pub fn centred_origin(&self, x: f64, y: f64) -> (i64, i64) {
        let (cx, cy) = self.world_cell(x, y);
        (cx.saturating_sub(self.width / 2), cy.saturating_sub(self.height / 2))
    }

    /// Moves the window so that its lower-left cell is `origin`, calling `clear(slot)` for
    /// every slot whose cell left the window (each slot at most once).
    /// The origin is clamped so the whole window fits in `i64`; a move whose offset
    /// overflows `i64` is a full jump: every slot is cleared once.
    pub fn move_to(&mut self, origin: (i64, i64), mut clear: impl FnMut(usize)) {
        let origin = (origin.0.min(i64::MAX - self.width), origin.1.min(i64::MAX - self.height));
        let delta = origin.0.checked_sub(self.origin.0).zip(origin.1.checked_sub(self.origin.1));
        let Some((dx, dy)) = delta else {
            (0..self.len()).for_each(&mut clear);
            self.origin = origin;
            return;
        };
        if dx == 0 && dy == 0 {
            return;
        }
        if dx.unsigned_abs() >= self.width as u64 || dy.unsigned_abs() >= self.height as u64 {
            (0..self.len()).for_each(&mut clear);
            self.origin = origin;
            return;
        }
        // Rows that leave: every slot in them. Columns that leave: only rows that stay, so
        // no slot is cleared twice.
        let left_rows = leaving(self.origin.1, dy, self.height);
        let left_cols = leaving(self.origin.0, dx, self.width);
        for gy in left_rows.clone() {
            let row = gy.rem_euclid(self.height) * self.width;
            (0..self.width).for_each(|col| clear((row + col) as usize));
        }
        for gy in self.origin.1..self.origin.1 + self.height {
            if left_rows.contains(&gy) {
                continue;
            }
            let row = gy.rem_euclid(self.height) * self.width;
            for gx in left_cols.clone() {
                clear((row + gx.rem_euclid(self.width)) as usize);
            }
        }
        self.origin = origin;
    }
}

/// World coordinates along one axis that leave a window starting at `start` of `size`
/// cells when it moves by `delta`.
fn leaving(start: i64, delta: i64, size: i64) -> std::ops::Range<i64> {
    if delta > 0 {
        start..start + delta
    } else {
        start + size + delta..start + size
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Storage that remembers which world cell each slot holds; checks every invariant.
    struct Tracked {
        window: Window,
        owner: Vec<Option<(i64, i64)>>,
    }

    impl Tracked {
        fn new(w: u32, h: u32) -> Tracked {
            let window = Window::new(0.5, w, h, (0, 0));
            let mut owner = vec![None; window.len()];
            for i in 0..window.len() {
                let c = (i as i64 % i64::from(w), i as i64 / i64::from(w));
                owner[window.slot(c).unwrap()] = Some(c);
            }
            Tracked { window, owner }
        }

        fn move_to(&mut self, origin: (i64, i64)) {
            let before = self.owner.clone();
            let mut cleared = vec![0u32; self.owner.len()];
            self.window.move_to(origin, |s| cleared[s] += 1);
            for (slot, was) in before.iter().enumerate() {
                let c = was.unwrap();
                if self.window.contains(c) {
                    assert_eq!(cleared[slot], 0, "slot {slot} of a staying cell {c:?} was cleared");
                    assert_eq!(self.window.slot(c), Some(slot), "staying cell {c:?} moved slot");
                } else {
                    assert_eq!(cleared[slot], 1, "slot {slot} of leaving cell {c:?} cleared {} times", cleared[slot]);
                }
            }
            // Every window cell has a unique slot, that slot now belongs to it, and the
            // slot maps back to it.
            let mut seen = vec![false; self.owner.len()];
            let w = self.window.width();
            for i in 0..self.window.len() {
                let c = (origin.0 + (i % w) as i64, origin.1 + (i / w) as i64);
                let slot = self.window.slot(c).unwrap();
                assert_eq!(self.window.world_of_slot(slot), c, "index {i} at origin {origin:?}");
                assert!(!seen[slot], "two cells share slot {slot}");
                seen[slot] = true;
                self.owner[slot] = Some(c);
            }
        }
    }

    #[test]
    fn wraps_around_in_both_axes_and_back() {
        let mut t = Tracked::new(5, 4);
        for origin in [(1, 0), (3, 0), (3, 2), (7, 5), (6, 4), (-2, -3), (-9, 1), (-9, -12)] {
            t.move_to(origin);
        }
    }

    #[test]
    fn long_drive_keeps_every_invariant() {
        let mut t = Tracked::new(7, 6);
        let mut state = 0x9e3779b97f4a7c15u64;
        let mut origin = (0i64, 0i64);
        for _ in 0..5000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let step = |v: u64| (v % 5) as i64 - 2;
            origin = (origin.0 + step(state), origin.1 + step(state >> 8));
            if state.is_multiple_of(97) {
                origin = (origin.0 + 11, origin.1 - 9);
            }
            t.move_to(origin);
        }
    }

    #[test]
    fn centring_puts_the_robot_in_the_middle() {
        let w = Window::new(0.25, 160, 160, (0, 0));
        assert_eq!(w.centred_origin(10.1, -3.0), (40 - 80, -12 - 80));
    }

    #[test]
    fn extreme_origins_are_one_full_jump_not_a_loop_or_a_panic() {
        let mut w = Window::new(0.25, 160, 160, (0, 0));
        for target in [(i64::MIN, 0), (i64::MAX, i64::MAX), (0, i64::MIN), (-4, 3)] {
            let mut cleared = 0usize;
            w.move_to(target, |_| cleared += 1);
            assert!(cleared <= w.len(), "moving to {target:?} cleared {cleared} slots");
            assert!(w.origin().0.checked_add(160).is_some() && w.origin().1.checked_add(160).is_some());
        }
        let far = w.centred_origin(-1e19, f64::MAX);
        let mut cleared = 0usize;
        w.move_to(far, |_| cleared += 1);
        assert_eq!(cleared, w.len());
        assert!(!w.contains((i64::MIN, i64::MIN)));
    }
}
