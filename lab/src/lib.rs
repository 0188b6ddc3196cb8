//! pendulab's lab itself, with no transport: sessions, runs, the real-time shards, plants,
//! the run store and the telemetry hub. It never depends on axum, hyper, tower or zenoh;
//! `pendulab-server` adapts it to HTTP and zenoh.
//!
//! # Layout
//! - [`device`]: the host side of a device link (UDP or serial, its own I/O threads),
//!   device URLs and the counts → radians calibration.

pub mod device;
