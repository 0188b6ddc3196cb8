//! End-to-end tests against the real `pendulab-server` binary on a free loopback port.
//!
//! One test binary, modules inside. Tests take [`serial`] so timing-sensitive ones do not
//! share two cores with a batch run of another test.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::{Mutex, MutexGuard};

mod api;
mod bench;
mod budgets;
mod cli;
mod contract;
mod docs;
mod durability;
mod external;
mod foxglove;
mod hardening;
mod identify;
mod identify_rig;
mod imports;
mod layers;
mod limits;
mod residual;
mod rig;
mod runs;
mod security;
mod sessions;
mod sites;
mod studies;
mod swing;
mod telemetry;
mod tls;
mod web;
mod zenoh;
mod zenoh_acl;

/// Runs tests one at a time (a poisoned lock from a failed test still serializes).
fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// A short maneuver, so batch runs stay quick in debug builds.
fn short(duration_s: f64) -> pendulab_test_support::Value {
    pendulab_test_support::json!({"duration_s": duration_s})
}
