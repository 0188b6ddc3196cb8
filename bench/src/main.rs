//! `pendulab-bench`: see the crate docs (`cargo doc -p pendulab-bench`) or `--help`.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use pendulab_bench::report::{load_average, Report, Runs};
use pendulab_bench::scenarios::{self, Ctx};
use pendulab_bench::{client, core, identify, residual, server};

#[derive(Debug, Parser)]
#[command(
    name = "pendulab-bench",
    version,
    about = "pendulab's benchmark harness: every performance goal against a same-run baseline"
)]
struct Args {
    /// Runs per figure (each figure is their median, with min and max).
    #[arg(long, default_value_t = 3, global = true)]
    runs: usize,
    /// Measurement window of one run, in seconds.
    #[arg(long, default_value_t = 10.0, global = true)]
    seconds: f64,
    /// The pendulab-server binary [default: beside this one].
    #[arg(long, global = true, value_name = "FILE")]
    server_bin: Option<PathBuf>,
    /// A flag for every server started, repeatable: `--server-arg=--rt-threads=1`.
    #[arg(long, global = true, value_name = "ARG", allow_hyphen_values = true)]
    server_arg: Vec<String>,
    /// Where the JSON report goes [default: bench-<scenario>.json].
    #[arg(long, global = true, value_name = "FILE")]
    out: Option<PathBuf>,
    /// The empty loop's spin margin, µs (the server's default is 150).
    #[arg(long, default_value_t = 150, global = true)]
    spin_margin_us: u64,
    /// Where the client processes run: `auto`, off the CPUs the server pinned its shards
    /// to (as clients on other machines would be); `any`; or CPUs, comma-separated
    /// [default: auto].
    #[arg(
        long,
        global = true,
        value_name = "CPUS|auto|any",
        default_value = "auto"
    )]
    client_cpus: client::ClientCpus,
    #[command(subcommand)]
    scenario: Scenario,
}

#[derive(Debug, Subcommand)]
enum Scenario {
    /// Closed-loop LQG steps/s, DARE and linearize + ZOH per second, each beside a naive
    /// twin on heap matrices (no server).
    Core {
        /// Seconds per measurement.
        #[arg(long, default_value_t = 1.0)]
        per: f64,
    },
    /// N concurrent 1 kHz sessions (recording) beside the empty loop.
    Sessions {
        /// Session counts to measure [default: 1 100].
        counts: Vec<usize>,
        /// Find the largest N within the goal instead.
        #[arg(long)]
        search: bool,
        /// Search: first N (doubled until a point fails).
        #[arg(long, default_value_t = 25)]
        from: usize,
        /// Search: largest N tried.
        #[arg(long, default_value_t = 400)]
        max: usize,
        /// Search: resolution, sessions.
        #[arg(long, default_value_t = 10)]
        step: usize,
    },
    /// Step → WebSocket client and step → zenoh subscriber latency (other processes).
    Latency,
    /// One session to N WebSocket clients and N zenoh subscribers (other processes).
    Fanout {
        /// Clients of each kind.
        #[arg(default_value_t = 100)]
        n: usize,
    },
    /// REST throughput and latency, and an API burst beside 20 running sessions.
    Api {
        /// Burst rate, requests per second.
        #[arg(long, default_value_t = 2000.0)]
        rate: f64,
    },
    /// 20 streaming sessions for a while; the server's RSS over time.
    Soak {
        /// Length, minutes.
        #[arg(long, default_value_t = 10.0)]
        minutes: f64,
        /// RSS sampling interval, seconds.
        #[arg(long, default_value_t = 10.0)]
        every: f64,
    },
    /// core, sessions 1 and 100, latency, fanout 100 and api, in that order.
    All,
    /// A client process (the scenarios start these).
    #[command(hide = true)]
    Client {
        #[command(subcommand)]
        kind: ClientKind,
    },
}

#[derive(Debug, Subcommand)]
enum ClientKind {
    Ws {
        #[arg(long)]
        url: Vec<String>,
        #[arg(long)]
        token: String,
        #[arg(long, default_value_t = 1)]
        clients: usize,
        #[arg(long)]
        seconds: f64,
    },
    Zenoh {
        #[arg(long)]
        endpoint: String,
        #[arg(long)]
        node: String,
        #[arg(long)]
        session: String,
        #[arg(long, default_value_t = 1)]
        clients: usize,
        #[arg(long)]
        seconds: f64,
    },
    Api {
        #[arg(long)]
        base: String,
        #[arg(long)]
        token: String,
        #[arg(long)]
        what: String,
        #[arg(long, default_value_t = 4)]
        threads: usize,
        #[arg(long, default_value_t = 0.0)]
        rate: f64,
        #[arg(long)]
        seconds: f64,
        #[arg(long)]
        max: u64,
    },
}

fn client_main(kind: ClientKind) -> anyhow::Result<()> {
    let json = match kind {
        ClientKind::Ws {
            url,
            token,
            clients,
            seconds,
        } => serde_json::to_string(&client::run_ws(&url, &token, clients, seconds)?)?,
        ClientKind::Zenoh {
            endpoint,
            node,
            session,
            clients,
            seconds,
        } => serde_json::to_string(&client::run_zenoh(
            &endpoint, &node, &session, clients, seconds,
        )?)?,
        ClientKind::Api {
            base,
            token,
            what,
            threads,
            rate,
            seconds,
            max,
        } => serde_json::to_string(&client::run_api(
            &base, &token, &what, threads, rate, seconds, max,
        )?)?,
    };
    println!("{json}");
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let scenario = match args.scenario {
        Scenario::Client { kind } => {
            if let client::ClientCpus::List(cpus) = &args.client_cpus {
                // Before any thread starts: the client's threads inherit it.
                pendulab_lab::rt::pin_current_thread(cpus)
                    .map_err(|e| anyhow::anyhow!("--client-cpus: {e}"))?;
            }
            return client_main(kind);
        }
        s => s,
    };
    client::pin_clients(args.client_cpus.clone());
    let name = match &scenario {
        Scenario::Core { .. } => "core",
        Scenario::Sessions { .. } => "sessions",
        Scenario::Latency => "latency",
        Scenario::Fanout { .. } => "fanout",
        Scenario::Api { .. } => "api",
        Scenario::Soak { .. } => "soak",
        Scenario::All => "all",
        Scenario::Client { .. } => "client",
    };
    let mut report = Report::new();
    let needs_server = !matches!(scenario, Scenario::Core { .. });
    let ctx = Ctx {
        server_bin: if needs_server {
            server::server_binary(args.server_bin.as_deref())?
        } else {
            PathBuf::new()
        },
        server_args: args.server_arg.clone(),
        runs: args.runs.max(1),
        seconds: args.seconds,
        spin_margin: Duration::from_micros(args.spin_margin_us),
    };
    let core_runs = |per: f64, report: &mut Report| {
        let mut runs = Runs::default();
        for _ in 0..ctx.runs {
            core::run_once(per, &mut runs);
            identify::run_once(&mut runs);
            residual::run_once(per, &mut runs);
        }
        report.figures.extend(runs.figures("core"));
    };
    match scenario {
        Scenario::Core { per } => core_runs(per, &mut report),
        Scenario::Sessions {
            counts,
            search,
            from,
            max,
            step,
        } => {
            if search {
                scenarios::search(&ctx, from, max, step, &mut report)?;
            } else {
                let counts = if counts.is_empty() {
                    vec![1, 100]
                } else {
                    counts
                };
                for n in counts {
                    scenarios::sessions(&ctx, n, &mut report)?;
                }
            }
        }
        Scenario::Latency => scenarios::latency(&ctx, &mut report)?,
        Scenario::Fanout { n } => scenarios::fanout(&ctx, n, &mut report)?,
        Scenario::Api { rate } => scenarios::api(&ctx, rate, &mut report)?,
        Scenario::Soak { minutes, every } => scenarios::soak(&ctx, minutes, every, &mut report)?,
        Scenario::All => {
            core_runs(1.0, &mut report);
            scenarios::sessions(&ctx, 1, &mut report)?;
            scenarios::sessions(&ctx, 100, &mut report)?;
            scenarios::latency(&ctx, &mut report)?;
            scenarios::fanout(&ctx, 100, &mut report)?;
            scenarios::api(&ctx, 2000.0, &mut report)?;
        }
        Scenario::Client { .. } => {}
    }
    report.machine.load_end = load_average();
    print!("{}", report.table());
    let out = args
        .out
        .unwrap_or_else(|| PathBuf::from(format!("bench-{name}.json")));
    std::fs::write(&out, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("writing {}", out.display()))?;
    eprintln!("report: {}", out.display());
    Ok(())
}
