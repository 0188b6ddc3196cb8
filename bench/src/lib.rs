//! `pendulab-bench`: one harness for every performance goal of pendulab, each figure
//! beside a baseline measured in the same run, so a ratio survives a noisy machine where
//! an absolute figure does not.
//!
//! # Running it
//!
//! ```text
//! cargo build --release -p pendulab-server -p pendulab-bench
//! target/release/pendulab-bench core                     # no server: the mathematics
//! target/release/pendulab-bench sessions 1 100           # N concurrent 1 kHz sessions
//! target/release/pendulab-bench sessions --search        # the largest N within the goal
//! target/release/pendulab-bench latency                  # step → WS / zenoh client
//! target/release/pendulab-bench fanout 100               # 100 WS + 100 zenoh clients
//! target/release/pendulab-bench api                      # REST, and a 2000 req/s burst
//! target/release/pendulab-bench soak --minutes 10        # RSS of 20 streaming sessions
//! target/release/pendulab-bench all                      # all but soak, ≈ 10 min
//! ```
//!
//! Common flags: `--runs R` (default 3: each figure is the median of R runs, with min and
//! max), `--seconds S` (measurement window, default 10), `--server-arg=FLAG` (repeatable,
//! passed to every server: `--server-arg=--rt-threads=2 --server-arg=--no-rt`),
//! `--server-bin FILE` (default: `pendulab-server` beside this binary), `--out FILE`
//! (the JSON report; default `bench-<scenario>.json`) and `--client-cpus` (where the
//! client processes run: `auto`, the default, keeps them off the CPUs the server pinned
//! its shards to, as clients on other machines would be; `any`; or a list). The table
//! goes to stdout.
//!
//! # What each scenario does
//!
//! Every scenario but `core` starts the real release `pendulab-server` in a fresh temp
//! data dir on `127.0.0.1:0` (zenoh on a free loopback port, auth on: the bench reads
//! `<data dir>/admin.token`), one server per run, and stops it with SIGTERM.
//!
//! - `core` ([`core`]): closed-loop LQG steps/s on one core, DARE solves/s and
//!   linearize + ZOH/s, each beside a naive twin (the same mathematics on heap `DMatrix`
//!   matrices) timed in the same run; the ratios are the stable figures. Beside them
//!   [`identify`]: the fit of a 20 s, 1 kHz run (`identify_20s_ms`, goal < 1000 on one
//!   core) and the RK4 simulation of the same run timed alongside; and [`residual`]: the
//!   Table 1 LQG loop with and without the live residual beside it, alternated in rounds
//!   (`residual_loop_ratio`, `residual_ns_per_step` against the 1 ms period).
//! - `sessions N` ([`scenarios::sessions`]): first the **empty loop** (a thread of this
//!   process pacing itself to 1 ms deadlines like a shard: sleep to 150 µs before, spin,
//!   same miss rule, at the SCHED_FIFO priority the server's shards got, on the CPUs they
//!   were pinned to) for one window
//!   while the server idles; then N Table 1 LQG sessions created and started over REST
//!   (every run is recorded to SQLite), 1 s of warm-up, and one window: misses and steps
//!   from each session's `/stats` before and after; period p50/p99/max of the worst
//!   session (cumulative since its start); the server's CPU from `/proc/<pid>/stat`, per
//!   session after the idle server's own; CPU by thread in the JSON detail. The goal:
//!   misses ≤ the empty loop's + 0.05 percentage points. `--search` doubles N from
//!   `--from` until a point fails, then bisects to `--step`; a point whose runs fall on
//!   both sides of the goal is run again and judged on the median of every run (one host
//!   stall is the goal's whole allowance). Every window also records the time the host
//!   stole from the CPUs (`host_steal_ms`, [`host`]), beside the misses.
//! - `latency` ([`scenarios::latency`]): one session, one WebSocket client (1000
//!   batches/s, decimation 1) and one zenoh subscriber, each in its own child process
//!   (`pendulab-bench client …`); latency is receive time − the frame's `ns` stamp (see
//!   [`client`] on the clock). Goal: p99 < 2 ms on both.
//! - `fanout N` ([`scenarios::fanout`]): one session with no clients, then one with N
//!   WebSocket clients (one child process, 50 batches/s) and N zenoh client sessions
//!   (another); misses of the second over the first (goal ≤ 1.2×) and whether every
//!   client got every sample (k without gaps, from the first to the last step). Misses
//!   are a few per thousand periods: use `--seconds 60`, at 20 s the ratio is the host's
//!   noise. Beside the misses, where the two cores went in each window: the server's CPU
//!   (by thread in the detail), each client process's, the whole guest's (what was
//!   neither idle nor stolen) and the host's steal. The clients share the machine under
//!   test, so they read of each message only what they check (`seq`, `k`, `ns`, the
//!   events), skipping the rest unparsed, and ask tungstenite for a 4 KiB read buffer.
//! - `api` ([`scenarios::api`]): 20 running sessions; [`scenarios::API_SLICES`] quiet
//!   windows alternated with as many burst windows (a child process sending
//!   `GET /api/v1/sessions` at `--rate`, default 2000/s, 8 connections, bounded in count
//!   and time), `--seconds` of each in all: the host's stalls come in clumps of seconds,
//!   so one quiet window followed by one burst window compares two moments rather than
//!   two loads. Goal: misses during the bursts ≤ the quiet windows' + 0.05 pp
//!   (`burst_excess_pp`; `burst_over_empty_loop_pp` is the same against the empty loop).
//!   The burst's p99 is the worst slice's. Then, sessions stopped, reads and creations
//!   (POST + DELETE) per second as fast as answers come, with latency percentiles.
//! - `soak` ([`scenarios::soak`]): 20 sessions, a WebSocket client on each and a zenoh
//!   subscriber, for `--minutes`; RSS every `--every` seconds; goal: every sample within
//!   ±10 % of the first. The curve is in the JSON detail.
//!
//! The JSON report ([`report::Report`]) records the command, the machine (cores, CPU
//! model, kernel, load average at start and end, whether the bench's baseline thread got
//! SCHED_FIFO, and the server's `/healthz` → `rt`), every figure with its runs, and each
//! scenario's detail.
//!
//! # Layout
//! - [`report`]: figures (median, min, max), the machine, the table and the JSON.
//! - [`pace`]: the empty-loop baseline and percentiles.
//! - [`host`]: the time the hypervisor steals from each CPU.
//! - [`core`]: the numerical core and its naive twins.
//! - [`residual`]: the loop with and without the live residual.
//! - [`server`]: one real server process: start, REST, `/proc` figures, stop.
//! - [`client`]: the child-process clients (WebSocket, zenoh, HTTP load).
//! - [`scenarios`]: the scenarios that drive a server.

pub mod client;
pub mod core;
pub mod host;
pub mod identify;
pub mod pace;
pub mod report;
pub mod residual;
pub mod scenarios;
pub mod server;
