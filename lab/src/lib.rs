//! pendulab's lab itself, with no transport: sessions, runs, the real-time shards, plants,
//! the run store and the telemetry hub. It never depends on axum, hyper, tower or zenoh;
//! `pendulab-server` adapts it to HTTP and zenoh.
