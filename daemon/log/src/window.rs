//! The last frames the logger wrote, kept so that every new file can start with them.
//!
//! A decision's memory reaches `M·t_mem` frames back (plus the history frames): right after a
//! rotation, the next decisions use frames that only the previous file holds. Writing the
//! window again at the head of each new file makes every file replayable on its own (as the
//! session's newest task is, see `FileSink::open`).
//!
//! The slots are allocated once, at start (a frame is ~120 KiB); keeping a frame is one copy.

use shm_types::wire::boxed_zeroed_slice;
use shm_types::LatentFrame;

/// Ring of the newest `capacity` frames written, oldest overwritten first.
pub(crate) struct FrameWindow {
    slots: Box<[LatentFrame]>,
    /// Frames kept since start (monotonic, not wrapped): the newest is at `(kept - 1) % len`.
    kept: u64,
}

impl FrameWindow {
    /// A window of `capacity` frames (0 keeps none), allocated here.
    pub(crate) fn new(capacity: usize) -> Self {
        let slots = if capacity == 0 {
            Box::default()
        } else {
            boxed_zeroed_slice(capacity)
        };
        Self { slots, kept: 0 }
    }

    /// Copies `frame` into the window, over its oldest frame once full.
    pub(crate) fn keep(&mut self, frame: &LatentFrame) {
        let len = self.slots.len() as u64;
        if len == 0 {
            return;
        }
        self.slots[(self.kept % len) as usize] = *frame;
        self.kept += 1;
    }

    /// Frames held, at most the capacity.
    pub(crate) fn len(&self) -> usize {
        (self.kept.min(self.slots.len() as u64)) as usize
    }

    /// The `i`-th held frame, oldest first (`i < len()`).
    pub(crate) fn get(&self, i: usize) -> &LatentFrame {
        let len = self.slots.len() as u64;
        let oldest = self.kept - self.len() as u64;
        &self.slots[((oldest + i as u64) % len) as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::FrameWindow;
    use shm_types::wire::boxed_zeroed;
    use shm_types::LatentFrame;

    fn seqs(w: &FrameWindow) -> Vec<u64> {
        (0..w.len()).map(|i| w.get(i).header.seq).collect()
    }

    #[test]
    fn keeps_the_newest_frames_oldest_first() {
        let mut w = FrameWindow::new(3);
        let mut f = boxed_zeroed::<LatentFrame>();
        assert_eq!(seqs(&w), Vec::<u64>::new());
        for seq in 1..=2 {
            f.header.seq = seq;
            w.keep(&f);
        }
        assert_eq!(seqs(&w), vec![1, 2]);
        for seq in 3..=7 {
            f.header.seq = seq;
            w.keep(&f);
        }
        assert_eq!(seqs(&w), vec![5, 6, 7]);
        let mut none = FrameWindow::new(0);
        none.keep(&f);
        assert_eq!(none.len(), 0);
    }
}
