//! Single-producer single-consumer ring of preallocated record slots.
//!
//! The producer (a planning or I/O thread) copies a record into the next free slot and publishes
//! it with one release store; it never allocates, never takes a lock and never waits: a full ring
//! counts a drop and returns. The consumer (the logger thread) reads the oldest slot *in place*
//! while it serialises it (the slot stays owned by the consumer until released), so a 160 KiB
//! record is copied exactly once, by the producer.
//!
//! SPSC is enforced by ownership: [`RecordSink`] and [`RingConsumer`] are unique, `Send`, not
//! `Clone` and not `Sync`.

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::Thread;

use shm_types::wire::{boxed_zeroed_slice, PlainData};

/// Keeps the producer's and consumer's indices on separate cache lines.
#[repr(align(64))]
struct Padded(AtomicU64);

struct Shared<T> {
    slots: Box<[UnsafeCell<T>]>,
    /// Next slot the consumer reads (monotonic count, not wrapped).
    head: Padded,
    /// Next slot the producer writes (monotonic count, not wrapped).
    tail: Padded,
    /// Records refused because the ring was full.
    dropped: AtomicU64,
}

// SAFETY: a slot is accessed by exactly one side at a time: the producer only writes slots in
// [tail, head + capacity), the consumer only reads slots in [head, tail); the acquire/release
// pairs on head and tail order those accesses.
unsafe impl<T: PlainData> Sync for Shared<T> {}
// SAFETY: T is Send (PlainData) and the indices are atomics.
unsafe impl<T: PlainData> Send for Shared<T> {}

/// Producer half: copies records into the ring. Never blocks, never allocates.
pub struct RecordSink<T: PlainData> {
    shared: Arc<Shared<T>>,
    /// Cached consumer position: re-read only when the ring looks full, which keeps the common
    /// push to one relaxed load of our own index and one release store.
    head_cache: u64,
    /// Logger thread to wake when the ring fills past half, so a burst does not wait for its poll.
    wake: Option<Thread>,
    /// Wake-ups sent (each an `unpark`, a futex syscall on the producer's thread).
    wakes: u64,
}

/// Consumer half, owned by the logger thread.
pub(crate) struct RingConsumer<T: PlainData> {
    shared: Arc<Shared<T>>,
}

/// Creates a ring of `capacity` zeroed slots (allocated here, once).
pub(crate) fn ring<T: PlainData>(capacity: usize) -> (RecordSink<T>, RingConsumer<T>) {
    let slots: Box<[T]> = boxed_zeroed_slice(capacity);
    // SAFETY: UnsafeCell<T> is repr(transparent) over T, so the slice layouts are identical.
    let slots: Box<[UnsafeCell<T>]> =
        unsafe { Box::from_raw(Box::into_raw(slots) as *mut [UnsafeCell<T>]) };
    let shared = Arc::new(Shared {
        slots,
        head: Padded(AtomicU64::new(0)),
        tail: Padded(AtomicU64::new(0)),
        dropped: AtomicU64::new(0),
    });
    (
        RecordSink {
            shared: shared.clone(),
            head_cache: 0,
            wake: None,
            wakes: 0,
        },
        RingConsumer { shared },
    )
}

impl<T: PlainData> RecordSink<T> {
    pub(crate) fn set_wake(&mut self, thread: Thread) {
        self.wake = Some(thread);
    }

    fn capacity(&self) -> u64 {
        self.shared.slots.len() as u64
    }

    /// Fills the next free slot in place with `fill` and queues it. The slot holds whatever an
    /// earlier record left there: `fill` must write every field it wants logged (for a
    /// [`super::DecisionRecord`], start with `clear()`). Returns false, counts a drop and does not
    /// call `fill` when the ring is full.
    pub fn push_with(&mut self, fill: impl FnOnce(&mut T)) -> bool {
        let tail = self.shared.tail.0.load(Ordering::Relaxed);
        if tail - self.head_cache >= self.capacity() {
            self.head_cache = self.shared.head.0.load(Ordering::Acquire);
            if tail - self.head_cache >= self.capacity() {
                self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                return false;
            }
        }
        let slot = &self.shared.slots[(tail % self.capacity()) as usize];
        // SAFETY: slot `tail` is free (checked against head above) and only this unique producer
        // writes free slots.
        fill(unsafe { &mut *slot.get() });
        self.shared.tail.0.store(tail + 1, Ordering::Release);
        // The cached head only grows stale (it is refreshed when the ring looks full), so it
        // overstates the fill: re-read the real head before waking, or a ring the logger keeps
        // empty would be woken on every push past the first half of each lap.
        if tail + 1 - self.head_cache > self.capacity() / 2 {
            self.head_cache = self.shared.head.0.load(Ordering::Acquire);
            if tail + 1 - self.head_cache > self.capacity() / 2 {
                if let Some(thread) = &self.wake {
                    thread.unpark();
                    self.wakes += 1;
                }
            }
        }
        true
    }

    /// Wake-ups sent to the logger thread so far.
    pub fn wakes(&self) -> u64 {
        self.wakes
    }

    /// Copies `record` into the next free slot; false (and a counted drop) when the ring is full.
    pub fn push(&mut self, record: &T) -> bool {
        self.push_with(|slot| *slot = *record)
    }

    /// Records refused so far because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// Slots in the ring.
    pub fn slots(&self) -> usize {
        self.shared.slots.len()
    }
}

impl<T: PlainData> RingConsumer<T> {
    /// Passes the oldest queued record to `read` and then frees its slot; `None` when empty.
    pub(crate) fn pop_with<R>(&mut self, read: impl FnOnce(&T) -> R) -> Option<R> {
        let head = self.shared.head.0.load(Ordering::Relaxed);
        let tail = self.shared.tail.0.load(Ordering::Acquire);
        if head == tail {
            return None;
        }
        let slot = &self.shared.slots[(head % self.shared.slots.len() as u64) as usize];
        // SAFETY: slot `head` was published by the producer's release store of tail and is not
        // reused until we release it below.
        let result = read(unsafe { &*slot.get() });
        self.shared.head.0.store(head + 1, Ordering::Release);
        Some(result)
    }

    pub(crate) fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    pub(crate) fn slots(&self) -> usize {
        self.shared.slots.len()
    }

    /// Records published and not yet taken. The acquire load makes everything the producer did
    /// before publishing them (e.g. pushing their inputs to other rings) visible to this thread.
    pub(crate) fn queued(&self) -> usize {
        let tail = self.shared.tail.0.load(Ordering::Acquire);
        (tail - self.shared.head.0.load(Ordering::Relaxed)) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::ring;

    #[test]
    fn full_ring_refuses_and_counts_then_frees_slots_in_order() {
        let (mut sink, mut consumer) = ring::<u64>(3);
        assert!(sink.push(&1) && sink.push(&2) && sink.push(&3));
        assert!(!sink.push(&4), "a full ring refuses");
        assert!(!sink.push_with(|_| panic!("fill must not run when full")));
        assert_eq!(sink.dropped(), 2);
        assert_eq!(consumer.pop_with(|v| *v), Some(1));
        assert!(sink.push(&5), "a freed slot is reused");
        let drained: Vec<u64> = std::iter::from_fn(|| consumer.pop_with(|v| *v)).collect();
        assert_eq!(drained, vec![2, 3, 5]);
        assert_eq!(consumer.pop_with(|v| *v), None);
        assert_eq!(consumer.dropped(), 2);
    }

    #[test]
    fn queued_counts_what_is_published_and_not_taken() {
        let (mut sink, mut consumer) = ring::<u64>(4);
        assert_eq!(consumer.queued(), 0);
        for i in 0..4u64 {
            assert!(sink.push(&i));
        }
        assert!(!sink.push(&9));
        assert_eq!(consumer.queued(), 4, "a refused push is not queued");
        consumer.pop_with(|_| ());
        assert!(sink.push(&4));
        consumer.pop_with(|_| ());
        assert_eq!(consumer.queued(), 3);
    }

    // The logger is woken when the ring is more than half full, and only then: a ring it keeps
    // drained costs the producer no syscall, however many laps it goes.
    #[test]
    fn the_logger_is_woken_only_past_half_full() {
        let (mut sink, mut consumer) = ring::<u64>(16);
        sink.set_wake(std::thread::current());
        for i in 0..1_000u64 {
            assert!(sink.push(&i));
            assert_eq!(consumer.pop_with(|v| *v), Some(i));
        }
        assert_eq!(sink.wakes(), 0, "a drained ring never wakes the logger");
        // Filling it: the pushes that leave more than 8 of 16 slots queued wake it.
        for i in 0..16u64 {
            assert!(sink.push(&i));
        }
        assert_eq!(sink.wakes(), 8);
    }

    #[test]
    fn records_cross_threads_intact_and_in_order() {
        let (mut sink, mut consumer) = ring::<[u64; 4]>(8);
        let producer = std::thread::spawn(move || {
            let mut sent = 0u64;
            for i in 0..20_000u64 {
                if sink.push(&[i, i * 2, i * 3, !i]) {
                    sent += 1;
                }
            }
            (sent, sink.dropped())
        });
        let mut got = Vec::new();
        loop {
            match consumer.pop_with(|v| *v) {
                Some(v) => got.push(v),
                None if producer.is_finished() => {
                    if let Some(v) = consumer.pop_with(|v| *v) {
                        got.push(v);
                        continue;
                    }
                    break;
                }
                None => std::thread::yield_now(),
            }
        }
        let (sent, dropped) = producer.join().unwrap();
        assert_eq!(got.len() as u64, sent);
        assert_eq!(sent + dropped, 20_000);
        assert!(got
            .iter()
            .all(|v| v[1] == v[0] * 2 && v[2] == v[0] * 3 && v[3] == !v[0]));
        assert!(got.windows(2).all(|w| w[0][0] < w[1][0]));
    }
}
