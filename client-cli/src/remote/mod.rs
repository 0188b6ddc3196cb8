//! The commands against a running lab server: `session`, `run`, `runs`, `watch` and
//! `control`, and the HTTP, WebSocket and zenoh clients they share.
//!
//! # Layout
//! Each module imports only from those listed above it.
//! - [`problem`]: a refused request (status, problem detail) and the exit code it means.
//! - [`args`]: the clap types of these commands and the global `--server` / `--token`.
//! - [`tls`]: the roots an https:// server is checked against, the TLS stream under wss.
//! - [`client`]: [`client::Remote`]: requests with the bearer token, the WebSocket upgrade.
//! - [`table`]: aligned tables, key/value blocks, ages and UTC times.
//! - [`progress`]: following a real-time run's stream with an `indicatif` bar.
//! - [`session`]: `pendulab session …`.
//! - [`runs`]: `pendulab runs …`, and the output files (exports, plot) a run is written to.
//! - [`run`]: `pendulab run`: one experiment end to end, batch or real time.
//! - [`studies`]: a study on the server, posted and followed to its end with a bar.
//! - [`zlink`]: the CLI as a zenoh client (`--transport zenoh`): config, node name, readiness.
//! - [`watch`]: `pendulab watch SESSION`: a live terminal view of a session's stream.
//! - [`control`]: `pendulab control SESSION --lqr`: a client-side LQR as a session's
//!   external controller, over the WebSocket stream or zenoh.

pub mod problem;

pub mod args;
pub mod client;
pub mod tls;

pub mod table;

pub mod progress;

pub mod session;

pub mod runs;

pub mod run;

pub mod studies;

pub mod zlink;

pub mod control;
pub mod watch;
