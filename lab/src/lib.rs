//! pendulab's lab itself, with no transport: sessions, runs, the real-time shards, plants,
//! the run store and the telemetry hub. It never depends on axum, hyper, tower or zenoh
//! (the compiler enforces it: they are not among its dependencies); `pendulab-server`
//! adapts it to HTTP and zenoh and only translates.
//!
//! # Layout
//! Each module imports only from those listed above it.
//! - [`error`]: [`LabError`], the lab's own errors (not found, conflict, invalid, …).
//! - [`identify`]: identification jobs: a recorded run's base parameters fitted on a
//!   thread, with progress and cancel.
//! - [`ids`]: resources by a unique prefix of their id.
//! - [`access`]: the [`access::Principal`] a transport identified, and the one rule of
//!   who may read or drive a session.
//! - [`body`]: transport-neutral JSON decoding that names the field of every error, and
//!   the RFC 7396 merge of partial documents over a preset or a session's configuration.
//! - [`clock`]: the [`clock::Clock`] the loop reads time through (monotonic, or manual in
//!   tests), and the one Unix-time stamp of frames and observations.
//! - [`rt`]: what the OS grants the loop: SCHED_FIFO, mlockall, CPU affinity; one
//!   warning when refused.
//! - [`pacer`]: one loop's deadlines: grid, miss rule, catch-up; unit-tested under a
//!   manual clock.
//! - [`stats`]: the loop's timing histograms and counters.
//! - [`residual`]: the live residual: the design model's one-step-ahead prediction error
//!   as a consumer of the loop's samples, and the cell `/metrics` reads it from.
//! - [`run`]: a run's one state machine, its [`run::EndReason`], and the [`run::RunHandle`]
//!   (and the loop-freeze test hook the server serves under `--test-hooks`).
//! - [`batch`]: one recorder batch of samples as one compact blob (a store row).
//! - [`store`]: the SQLite run store and its writer thread.
//! - [`tokens`]: API tokens (hashed in the store, verified in constant time, revocable)
//!   and the first start's admin token file.
//! - [`export`]: a run's samples as CSV or MCAP.
//! - [`import`]: a trajectory recorded elsewhere as a run the store keeps.
//! - [`studies`]: design studies as a service: a bounded queue, the `rayon` worker pool
//!   (low priority, never the shards or the async runtime), points stored in SQLite,
//!   cancellation, progress events, CSV/JSON results.
//! - [`telemetry`]: per-session fan-out of the loop's samples and events to subscribers.
//! - [`external`]: the external controller's port: observations out, torques in.
//! - [`device`]: the host side of a device link (UDP or serial, its own I/O threads),
//!   device URLs and the counts → radians calibration.
//! - [`lease`]: a rig's booking: one holder for a fixed length, a queue behind.
//! - [`devices`]: the registry of rigs: add, list, get, delete, connect; one session each;
//!   persisted in the store and reopened at start; at most `max_devices`.
//! - [`plant`]: which [`pendulab_control::plant::Plant`] a session drives.
//! - [`shard`]: the real-time shards; the 1 kHz path, top to bottom, is `Job` in there.
//! - [`session`]: sessions and their life (idle → running ⇄ paused → ended).
//! - [`lab`]: the [`Lab`] facade the adapters hold: sessions, batch runs, analysis, runs,
//!   presets, studies.

pub mod access;
pub mod batch;
pub mod body;
pub mod clock;
pub mod device;
pub mod devices;
pub mod error;
pub mod export;
pub mod external;
pub mod identify;
pub mod ids;
pub mod import;
pub mod lab;
pub mod lease;
pub mod pacer;
pub mod plant;
pub mod residual;
pub mod rt;
pub mod run;
pub mod session;
pub mod shard;
pub mod stats;
pub mod store;
pub mod studies;
pub mod telemetry;
pub mod tokens;

pub use error::LabError;
pub use lab::Lab;
