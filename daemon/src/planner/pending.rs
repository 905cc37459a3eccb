//! The bounded queue of batches waiting for the compute thread, over a pool of preallocated
//! batch buffers: no allocation after start, and a full queue is visible as an empty pool.
//!
//! Served earliest deadline first (ties in arrival order): a batch due in 60 s (the default
//! window allows it; a second publisher or a policy whose deadline units are off) must not
//! keep the compute from one due in 100 ms, which would otherwise wait behind it and be
//! answered with candidate 0. The queue is kept in that order, so its order is the order the
//! compute will take the batches, which the deadline policy's "hopeless behind the ones ahead"
//! rule relies on.

use heapless::Deque;
use shm_types::wire::WireMessage;
use shm_types::CandidateBatch;

/// Batches waiting for the compute thread, at most.
pub const MAX_PENDING: usize = 16;

/// A batch waiting for the compute thread.
pub(super) struct Pending {
    pub batch: Box<CandidateBatch>,
    pub received_ns: u64,
    /// Trial generation at receipt (see [`super::context::FrameRing::start_executing`]).
    pub generation: u64,
}

/// Waiting batches in service order (earliest deadline first), and the free buffers: together
/// always [`MAX_PENDING`].
pub(super) struct PendingQueue {
    waiting: Deque<Pending, MAX_PENDING>,
    pool: Vec<Box<CandidateBatch>>,
}

impl PendingQueue {
    /// An empty queue with all [`MAX_PENDING`] buffers free.
    pub fn new() -> Self {
        Self {
            waiting: Deque::new(),
            pool: (0..MAX_PENDING)
                .map(|_| CandidateBatch::boxed_zeroed())
                .collect(),
        }
    }

    /// A free buffer, or `None` when every buffer holds a waiting batch (the queue is full).
    pub fn free_buffer(&mut self) -> Option<Box<CandidateBatch>> {
        self.pool.pop()
    }

    /// Returns a buffer to the pool once its batch is answered or handed to the compute job.
    pub fn recycle(&mut self, batch: Box<CandidateBatch>) {
        self.pool.push(batch);
    }

    /// Queues a batch behind every waiting one due no later than it, ahead of those due later.
    /// Its buffer came from [`free_buffer`](Self::free_buffer), so there is always room.
    pub fn push(&mut self, pending: Pending) {
        let deadline_ns = pending.batch.deadline_ns;
        let later = self
            .waiting
            .iter()
            .rev()
            .take_while(|p| p.batch.deadline_ns > deadline_ns)
            .count();
        // [due no later, due later] → [due later, due no later] → push → rotate the later ones
        // back behind it (bounded queue: no allocation).
        for _ in 0..later {
            let p = self.waiting.pop_back().expect("rotating");
            let _ = self.waiting.push_front(p);
        }
        if self.waiting.push_back(pending).is_err() {
            unreachable!("the pool bounds the pending queue");
        }
        for _ in 0..later {
            let p = self.waiting.pop_front().expect("rotating");
            let _ = self.waiting.push_back(p);
        }
    }

    /// The waiting batch to serve next: the earliest deadline.
    pub fn pop_next(&mut self) -> Option<Pending> {
        self.waiting.pop_front()
    }

    /// Removes the waiting batch received first (the stalest observation), for a full queue.
    pub fn pop_stalest(&mut self) -> Option<Pending> {
        let i = (0..self.waiting.len()).min_by_key(|&i| {
            let p = self.get(i).expect("index in range");
            (p.received_ns, i)
        })?;
        Some(self.remove(i))
    }

    pub fn len(&self) -> usize {
        self.waiting.len()
    }

    /// Waiting batches in service order.
    pub fn iter(&self) -> impl Iterator<Item = &Pending> {
        self.waiting.iter()
    }

    /// Waiting batch `i` (0 = served next).
    pub fn get(&self, i: usize) -> Option<&Pending> {
        self.waiting.iter().nth(i)
    }

    /// Removes waiting batch `i`, keeping the others in order (bounded queue: no allocation).
    pub fn remove(&mut self, i: usize) -> Pending {
        for _ in 0..i {
            let p = self.waiting.pop_front().expect("i < len");
            let _ = self.waiting.push_back(p);
        }
        let taken = self.waiting.pop_front().expect("i < len");
        for _ in i..self.waiting.len() {
            let p = self.waiting.pop_front().expect("rotating");
            let _ = self.waiting.push_back(p);
        }
        taken
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pending(queue: &mut PendingQueue, received_ns: u64) -> Pending {
        due(queue, received_ns, received_ns)
    }

    fn due(queue: &mut PendingQueue, received_ns: u64, deadline_ns: u64) -> Pending {
        let mut batch = queue.free_buffer().expect("a free buffer");
        batch.deadline_ns = deadline_ns;
        Pending {
            batch,
            received_ns,
            generation: 0,
        }
    }

    #[test]
    fn batches_are_served_earliest_deadline_first_ties_in_arrival_order() {
        let mut q = PendingQueue::new();
        // (received, deadline)
        for (t, d) in [(1, 50), (2, 10), (3, 50), (4, 30), (5, 10), (6, 90)] {
            let p = due(&mut q, t, d);
            q.push(p);
        }
        let order: Vec<u64> = q.iter().map(|p| p.received_ns).collect();
        assert_eq!(order, [2, 5, 4, 1, 3, 6]);
        assert_eq!(q.pop_next().map(|p| p.received_ns), Some(2));
        // A full queue gives up the batch received first, wherever it is in the order.
        assert_eq!(q.pop_stalest().map(|p| p.received_ns), Some(1));
        let order: Vec<u64> = q.iter().map(|p| p.received_ns).collect();
        assert_eq!(order, [5, 4, 3, 6]);
    }

    #[test]
    fn removing_from_the_middle_keeps_the_others_in_order() {
        let mut q = PendingQueue::new();
        for t in 1..=4 {
            let p = pending(&mut q, t);
            q.push(p);
        }
        assert_eq!(q.remove(1).received_ns, 2);
        let order: Vec<u64> = q.iter().map(|p| p.received_ns).collect();
        assert_eq!(order, [1, 3, 4]);
    }

    #[test]
    fn the_pool_runs_dry_exactly_when_the_queue_is_full() {
        let mut q = PendingQueue::new();
        for t in 0..MAX_PENDING as u64 {
            let p = pending(&mut q, t);
            q.push(p);
        }
        assert!(q.free_buffer().is_none());
        let oldest = q.pop_stalest().expect("full queue");
        assert_eq!(oldest.received_ns, 0);
        q.recycle(oldest.batch);
        assert!(q.free_buffer().is_some());
    }
}
