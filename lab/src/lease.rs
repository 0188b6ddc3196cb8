//! A rig's booking: one holder at a time for a fixed length, renewable, released
//! explicitly, and a first-come queue behind it, as on a remote-lab booking page. Pure
//! bookkeeping over a clock reading passed in (ms since the Unix epoch), so it is tested
//! without waiting; [`crate::devices::Devices`] holds one per rig and the lab's lease
//! thread calls [`Lease::expire`].

use std::collections::VecDeque;

use pendulab_protocol::rig::LeaseInfo;

/// The default lease length.
pub const DEFAULT_MINUTES: u32 = 15;
/// The longest lease one request may ask for.
pub const MAX_MINUTES: u32 = 240;

/// Who holds a rig, until when.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Hold {
    name: String,
    expires_ms: i64,
}

/// One place in the queue.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Waiting {
    name: String,
    minutes: u32,
}

/// What a lease request got.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Grant {
    /// The caller holds the rig until then (new, or renewed).
    Held {
        /// When it ends (ms since the Unix epoch).
        expires_ms: i64,
    },
    /// The caller waits: 1 is next.
    Queued {
        /// Place in the queue, from 1.
        position: usize,
        /// When the rig should come to them, if everyone ahead uses their whole lease.
        estimate_ms: i64,
    },
}

/// A rig's booking.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Lease {
    holder: Option<Hold>,
    queue: VecDeque<Waiting>,
}

fn ms(minutes: u32) -> i64 {
    i64::from(minutes) * 60_000
}

impl Lease {
    /// A rig nobody holds.
    pub fn new() -> Self {
        Self::default()
    }

    /// The holder at `now` (an expired hold is nobody's).
    pub fn holder(&self, now: i64) -> Option<&str> {
        self.holder
            .as_ref()
            .filter(|h| now < h.expires_ms)
            .map(|h| h.name.as_str())
    }

    /// Whether `name` holds the rig at `now`.
    pub fn holds(&self, name: &str, now: i64) -> bool {
        self.holder(now) == Some(name)
    }

    /// `name` asks for the rig for `minutes` (1..=[`MAX_MINUTES`], checked by the caller):
    /// the holder renews from now; a free rig is theirs when nobody waits ahead of them;
    /// anyone else joins the queue once (asking again tells their place).
    pub fn request(&mut self, name: &str, minutes: u32, now: i64) -> Grant {
        self.expire(now);
        if let Some(h) = &mut self.holder {
            if h.name == name {
                h.expires_ms = now + ms(minutes);
                return Grant::Held {
                    expires_ms: h.expires_ms,
                };
            }
        } else if self.queue.front().is_none_or(|w| w.name == name) {
            self.queue.pop_front();
            let expires_ms = now + ms(minutes);
            self.holder = Some(Hold {
                name: name.to_string(),
                expires_ms,
            });
            return Grant::Held { expires_ms };
        }
        let pos = match self.queue.iter().position(|w| w.name == name) {
            Some(i) => {
                self.queue[i].minutes = minutes;
                i
            }
            None => {
                self.queue.push_back(Waiting {
                    name: name.to_string(),
                    minutes,
                });
                self.queue.len() - 1
            }
        };
        Grant::Queued {
            position: pos + 1,
            estimate_ms: self.estimate(pos, now),
        }
    }

    /// When queue place `index` (from 0) should get the rig.
    fn estimate(&self, index: usize, now: i64) -> i64 {
        let free_at = self.holder.as_ref().map_or(now, |h| h.expires_ms.max(now));
        free_at
            + self
                .queue
                .iter()
                .take(index)
                .map(|w| ms(w.minutes))
                .sum::<i64>()
    }

    /// `name` gives the rig back, or leaves the queue; returns whether they held or waited.
    /// The next in the queue gets the rig from `now`.
    pub fn release(&mut self, name: &str, now: i64) -> bool {
        self.expire(now);
        if self.holder.as_ref().is_some_and(|h| h.name == name) {
            self.holder = None;
            self.promote(now);
            return true;
        }
        let before = self.queue.len();
        self.queue.retain(|w| w.name != name);
        before != self.queue.len()
    }

    /// Ends the hold of an admin's choosing (whoever holds it); the next one gets the rig.
    pub fn revoke(&mut self, now: i64) -> Option<String> {
        let gone = self.holder.take().map(|h| h.name);
        self.promote(now);
        gone
    }

    /// Ends a hold whose time is up; returns the name of whoever lost it (the next in the
    /// queue holds it from `now`).
    pub fn expire(&mut self, now: i64) -> Option<String> {
        match &self.holder {
            Some(h) if now >= h.expires_ms => {
                let gone = self.holder.take().map(|h| h.name);
                self.promote(now);
                gone
            }
            _ => None,
        }
    }

    fn promote(&mut self, now: i64) {
        if self.holder.is_none() {
            if let Some(w) = self.queue.pop_front() {
                self.holder = Some(Hold {
                    name: w.name,
                    expires_ms: now + ms(w.minutes),
                });
            }
        }
    }

    /// The wire form for `device`, seen by `caller` (their place: 0 holding, n waiting).
    pub fn info(&self, device: &str, caller: &str, now: i64) -> LeaseInfo {
        let holder = self.holder.as_ref().filter(|h| now < h.expires_ms);
        let waiting = self.queue.iter().position(|w| w.name == caller);
        LeaseInfo {
            device: device.to_string(),
            holder: holder.map(|h| h.name.clone()),
            expires_at_ms: holder.map(|h| h.expires_ms),
            queue: self.queue.iter().map(|w| w.name.clone()).collect(),
            position: if holder.is_some_and(|h| h.name == caller) {
                Some(0)
            } else {
                waiting.map(|i| i + 1)
            },
            estimate_at_ms: waiting.map(|i| self.estimate(i, now)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MIN: i64 = 60_000;

    #[test]
    fn one_holder_a_queue_and_promotion_in_order() {
        let mut l = Lease::new();
        assert_eq!(
            l.request("alice", 15, 0),
            Grant::Held {
                expires_ms: 15 * MIN
            }
        );
        assert_eq!(
            l.request("bob", 10, MIN),
            Grant::Queued {
                position: 1,
                estimate_ms: 15 * MIN
            }
        );
        assert_eq!(
            l.request("carol", 15, MIN),
            Grant::Queued {
                position: 2,
                estimate_ms: 25 * MIN
            }
        );
        // Asking again keeps one's place.
        assert!(matches!(
            l.request("bob", 10, 2 * MIN),
            Grant::Queued { position: 1, .. }
        ));
        assert!(l.holds("alice", 2 * MIN) && !l.holds("bob", 2 * MIN));
        // Renewal runs from now.
        assert_eq!(
            l.request("alice", 15, 10 * MIN),
            Grant::Held {
                expires_ms: 25 * MIN
            }
        );
        // Time up: bob holds it from that moment for his own length.
        assert_eq!(l.expire(25 * MIN), Some("alice".into()));
        assert!(l.holds("bob", 25 * MIN));
        assert_eq!(l.holder(35 * MIN), None, "bob's 10 minutes are up");
        assert_eq!(l.expire(35 * MIN), Some("bob".into()));
        assert!(l.holds("carol", 35 * MIN));
        // A release hands it on at once; leaving the queue is a release too.
        assert!(matches!(
            l.request("dave", 5, 36 * MIN),
            Grant::Queued { position: 1, .. }
        ));
        assert!(l.release("dave", 36 * MIN));
        assert!(l.release("carol", 37 * MIN));
        assert_eq!(l.holder(37 * MIN), None);
        assert!(!l.release("nobody", 37 * MIN));
    }

    #[test]
    fn a_free_rig_goes_to_whoever_waits_first() {
        let mut l = Lease::new();
        l.request("alice", 1, 0);
        l.request("bob", 1, 0);
        // alice's minute is up but nobody called expire: bob, first in the queue, still
        // comes before carol.
        assert!(matches!(
            l.request("carol", 1, 2 * MIN),
            Grant::Queued { .. }
        ));
        assert!(l.holds("bob", 2 * MIN));
        let info = l.info("d", "carol", 2 * MIN);
        assert_eq!(info.holder.as_deref(), Some("bob"));
        assert_eq!((info.position, info.queue.len()), (Some(1), 1));
        assert_eq!(info.estimate_at_ms, Some(3 * MIN));
        assert_eq!(l.info("d", "bob", 2 * MIN).position, Some(0));
        assert_eq!(l.revoke(2 * MIN), Some("bob".into()));
        assert!(l.holds("carol", 2 * MIN));
    }
}
