//! The link's never-block hand-offs: a seqlock of N words. A writer never waits for a
//! reader and a reader never waits at all: it retries a torn read a bounded number of
//! times and otherwise reports nothing new. The 1 kHz loop reads measurements and writes
//! commands through these, with atomics only (no lock, no syscall).

use std::sync::atomic::{fence, AtomicU64, Ordering};

/// How many times a reader retries a read torn by a concurrent write (each write is a few
/// stores, so one retry is nearly always enough).
const READ_RETRIES: usize = 64;

/// N words published together; readers see a consistent set or nothing.
#[derive(Debug)]
pub struct SeqSlot<const N: usize> {
    /// Even: stable; odd: a write in progress. 0: never written.
    version: AtomicU64,
    /// The published words.
    words: [AtomicU64; N],
}

impl<const N: usize> Default for SeqSlot<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> SeqSlot<N> {
    /// An empty slot (never written).
    pub fn new() -> Self {
        Self {
            version: AtomicU64::new(0),
            words: std::array::from_fn(|_| AtomicU64::new(0)),
        }
    }

    /// Publishes `words`; the newest write wins. Concurrent writers take turns (a writer
    /// only spins while another is between its first and last store).
    pub fn write(&self, words: [u64; N]) {
        let mut v = self.version.load(Ordering::Relaxed);
        loop {
            if v % 2 == 1 {
                std::hint::spin_loop();
                v = self.version.load(Ordering::Relaxed);
                continue;
            }
            match self
                .version
                .compare_exchange_weak(v, v + 1, Ordering::Acquire, Ordering::Relaxed)
            {
                Ok(_) => break,
                Err(now) => v = now,
            }
        }
        fence(Ordering::Release);
        for (slot, w) in self.words.iter().zip(words) {
            slot.store(w, Ordering::Relaxed);
        }
        self.version.store(v + 2, Ordering::Release);
    }

    /// The latest words with their version (which grows by 2 per write), or `None` if
    /// never written (or, rarely, torn by writes `READ_RETRIES` times in a row).
    pub fn read(&self) -> Option<(u64, [u64; N])> {
        for _ in 0..READ_RETRIES {
            let v1 = self.version.load(Ordering::Acquire);
            if v1 == 0 {
                return None;
            }
            if v1 % 2 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let words = std::array::from_fn(|i| self.words[i].load(Ordering::Relaxed));
            fence(Ordering::Acquire);
            if self.version.load(Ordering::Relaxed) == v1 {
                return Some((v1, words));
            }
        }
        None
    }

    /// The version of the latest write (0: never written), without reading the words.
    pub fn version(&self) -> u64 {
        self.version.load(Ordering::Acquire)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use std::sync::Arc;

    #[test]
    fn reads_see_the_newest_write_and_versions_grow() {
        let s = SeqSlot::<2>::new();
        assert_eq!(s.read(), None);
        s.write([1, 2]);
        assert_eq!(s.read(), Some((2, [1, 2])));
        s.write([3, 4]);
        assert_eq!(s.read(), Some((4, [3, 4])));
        assert_eq!(s.version(), 4);
    }

    #[test]
    fn concurrent_reads_are_never_torn() {
        // Two writers publish words that are all equal; a reader that saw a mix of two
        // writes would see different words.
        let s = Arc::new(SeqSlot::<4>::new());
        let writers: Vec<_> = (0..2u64)
            .map(|w| {
                let s = s.clone();
                std::thread::spawn(move || {
                    for i in 0..200_000u64 {
                        let x = i * 2 + w;
                        s.write([x, x, x, x]);
                    }
                })
            })
            .collect();
        let mut seen = 0u64;
        while !writers.iter().all(|w| w.is_finished()) {
            if let Some((v, words)) = s.read() {
                assert!(v % 2 == 0);
                assert!(words.iter().all(|&x| x == words[0]), "torn: {words:?}");
                seen += 1;
            }
        }
        for w in writers {
            w.join().unwrap();
        }
        assert_eq!(s.version(), 2 * 400_000);
        assert!(seen > 0);
    }
}
