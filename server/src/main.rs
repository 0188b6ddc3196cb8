//! `pendulab-server`: parse the options, bind, serve until SIGINT/SIGTERM.

use anyhow::Context as _;
use std::io::IsTerminal as _;

/// mimalloc, when built with `--features mimalloc` (glibc malloc otherwise).
#[cfg(feature = "mimalloc")]
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The zenoh target that would print the session's configuration, capped below debug.
const SESSION_CONFIG_LOG: &str = "zenoh::api::session=info";

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("PENDULAB_LOG")
                // zenoh's peer routing warns at every start that gossip (off here on
                // purpose: nothing is discovered beyond the configured endpoints) cannot
                // de-duplicate across region gateways, which pendulab does not use.
                .unwrap_or_else(|_| {
                    tracing_subscriber::EnvFilter::new("info,zenoh::net::routing::hat::peer=error")
                })
                // zenoh 1.10 logs its whole Config at debug when a session opens, and a
                // usrpwd password (--zenoh-config) is a plain string there, not a secret:
                // that target stays at info whatever PENDULAB_LOG asks.
                .add_directive(SESSION_CONFIG_LOG.parse().context("log directive")?),
        )
        // Colour codes are for a person at a terminal; in a log file or a journal they are noise.
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr)
        .init();
    // A bad option is a usage error: its message alone (no backtrace) and exit status 2.
    let mut config = match pendulab_server::config::from_command_line(std::env::args_os()) {
        Ok(c) => c,
        // clap's own: the help or version on stdout (0), or a parse error with usage (2).
        Err(pendulab_server::config::ConfigError::Usage(e)) => e.exit(),
        Err(e) => {
            eprintln!("pendulab-server: {e}");
            std::process::exit(2);
        }
    };
    // Decided once, here: the shard count and `auto` read the CPUs this thread may use,
    // which keep_off narrows.
    config.rt_threads = config.shard_count();
    let shard_cpus = config.shard_cpus();
    config.rt_cpus = pendulab_server::config::RtCpus::from_cpus(shard_cpus.clone());
    // Before any other thread starts, so the runtime, the recorder and zenoh inherit it:
    // off the shards' CPUs (the shards pin themselves onto them).
    if let Err(e) = pendulab_lab::rt::keep_off(&shard_cpus) {
        tracing::warn!("real-time: cannot keep the server off the shard CPUs: {e}");
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("pendulab-http")
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(config.listen)
            .await
            .with_context(|| format!("binding {}", config.listen))?;
        // On stdout, one line, for scripts and tests that started us with port 0: printed
        // once the admin token file exists, so whoever reads the line can read the token.
        let token_file =
            (!config.no_auth).then(|| config.data_dir.join(pendulab_lab::tokens::ADMIN_FILE));
        let scheme = config.scheme();
        let ready = move |addr: std::net::SocketAddr| {
            println!("listening on {scheme}://{addr}");
            // For the person who just started it: where to point a browser and what to
            // log in with (the path, never the token itself).
            match &token_file {
                Some(file) => eprintln!(
                    "dashboard: {scheme}://{addr}/  (log in with the admin token in {})",
                    file.display()
                ),
                None => eprintln!("dashboard: {scheme}://{addr}/  (auth is off)"),
            }
        };
        pendulab_server::serve(listener, config, pendulab_server::shutdown::signal(), ready)
            .await?;
        Ok(())
    })
}
