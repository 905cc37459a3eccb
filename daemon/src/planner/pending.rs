//! The bounded queue of batches waiting for the compute thread, over a pool of preallocated
//! batch buffers: no allocation after start, and a full queue is visible as an empty pool.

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

/// Waiting batches, oldest first, and the free buffers: together always [`MAX_PENDING`].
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

    /// Queues a batch behind the others. Its buffer came from [`free_buffer`](Self::free_buffer),
    /// so there is always room.
    pub fn push(&mut self, pending: Pending) {
        if self.waiting.push_back(pending).is_err() {
            unreachable!("the pool bounds the pending queue");
        }
    }

    /// The oldest waiting batch.
    pub fn pop_oldest(&mut self) -> Option<Pending> {
        self.waiting.pop_front()
    }

    pub fn len(&self) -> usize {
        self.waiting.len()
    }

    /// Waiting batches, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &Pending> {
        self.waiting.iter()
    }

    /// Waiting batch `i` (0 = oldest).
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
        Pending {
            batch: queue.free_buffer().expect("a free buffer"),
            received_ns,
            generation: 0,
        }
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
        let oldest = q.pop_oldest().expect("full queue");
        assert_eq!(oldest.received_ns, 0);
        q.recycle(oldest.batch);
        assert!(q.free_buffer().is_some());
    }
}
