//! Sustained samples/s into the run store: the batch-row store (a blob per recorder
//! batch, through the real writer thread) against the row-per-sample layout it replaced,
//! measured in the same run on the same disk.
//!
//! ```text
//! cargo run --release -p pendulab-lab --example store_bench -- [SAMPLES] [ROUNDS]
//! ```
//!
//! Each round writes SAMPLES samples (default 2,000,000) as 100-sample batches of 20
//! interleaved runs (as 20 sessions at 1 kHz would), into a fresh database in the
//! system's temp directory, and times until the last is committed. The baseline repeats
//! the old writer's statement (one 18-column row per sample, `INSERT OR REPLACE` into a
//! `WITHOUT ROWID` table, 256 batches a transaction). Rounds alternate; medians, min and
//! max are printed, and the ratio of the medians.

use std::path::Path;
use std::time::{Duration, Instant};

use pendulab_lab::store::{now_ms, RunKind, Store, StoreMsg};
use pendulab_protocol::Sample;
use rusqlite::params;

const BATCH: usize = 100;
/// The row-per-sample table as the store made it before the batch format.
const SAMPLE_ROWS: &str = "CREATE TABLE IF NOT EXISTS samples (
    run INTEGER NOT NULL, k INTEGER NOT NULL, t REAL NOT NULL,
    x0 REAL, x1 REAL, x2 REAL, x3 REAL, xh0 REAL, xh1 REAL, xh2 REAL, xh3 REAL,
    y0 REAL, y1 REAL, r0 REAL, r1 REAL, r2 REAL, r3 REAL, u REAL,
    PRIMARY KEY (run, k)
) WITHOUT ROWID;";
const RUNS: usize = 20;

fn sample(k: u64) -> Sample {
    let v = |i: u64| ((k * 31 + i) as f64 * 0.013).sin();
    Sample {
        k,
        t: k as f64 * 1e-3,
        x: [v(1), v(2), v(3), v(4)],
        x_hat: [v(5), v(6), v(7), v(8)],
        y: [v(9), v(10)],
        r: [v(11), v(12), v(13), v(14)],
        u: v(15),
    }
}

fn batches(total: usize) -> Vec<(usize, Vec<Sample>)> {
    let per_run = total / RUNS;
    let mut out = Vec::new();
    for b in 0..per_run / BATCH {
        for run in 0..RUNS {
            let k0 = (b * BATCH) as u64;
            out.push((run, (k0..k0 + BATCH as u64).map(sample).collect()));
        }
    }
    out
}

/// The batch-row store, through its writer thread: samples/s.
fn batch_rows(dir: &Path, total: usize) -> anyhow::Result<f64> {
    let store = Store::open(dir, 16_384)?;
    let tx = store.handle()?;
    for run in 0..RUNS {
        tx.send_blocking(StoreMsg::RunStart {
            id: format!("run{run}"),
            session_id: None,
            kind: RunKind::RealTime,
            plant: "simulated".into(),
            started_ms: now_ms(),
            config: Box::default(),
        })?;
    }
    let work = batches(total);
    let n: usize = work.iter().map(|(_, s)| s.len()).sum();
    let ids: Vec<String> = (0..RUNS).map(|r| format!("run{r}")).collect();
    let t0 = Instant::now();
    for (run, samples) in work {
        let msg = tx.samples(&ids[run], samples);
        tx.send_blocking(msg)?;
    }
    while store.backlog().samples() > 0 {
        std::thread::sleep(Duration::from_micros(200));
    }
    let dt = t0.elapsed().as_secs_f64();
    // The writer ends once every sender is gone.
    drop(tx);
    store.close();
    Ok(n as f64 / dt)
}

/// The row-per-sample layout the store used before, with the old writer's statement and
/// transaction size: samples/s.
fn sample_rows(dir: &Path, total: usize) -> anyhow::Result<f64> {
    std::fs::create_dir_all(dir)?;
    let mut conn = rusqlite::Connection::open(dir.join("rows.sqlite"))?;
    conn.pragma_update(None, "journal_mode", "WAL")?;
    conn.pragma_update(None, "synchronous", "NORMAL")?;
    conn.execute_batch(SAMPLE_ROWS)?;
    let work = batches(total);
    let n: usize = work.iter().map(|(_, s)| s.len()).sum();
    let t0 = Instant::now();
    for chunk in work.chunks(256) {
        let txn = conn.transaction()?;
        {
            let mut stmt = txn.prepare_cached(
                "INSERT OR REPLACE INTO samples VALUES
                 (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18)",
            )?;
            for (run, samples) in chunk {
                for s in samples {
                    stmt.execute(params![
                        *run as i64,
                        s.k as i64,
                        s.t,
                        s.x[0],
                        s.x[1],
                        s.x[2],
                        s.x[3],
                        s.x_hat[0],
                        s.x_hat[1],
                        s.x_hat[2],
                        s.x_hat[3],
                        s.y[0],
                        s.y[1],
                        s.r[0],
                        s.r[1],
                        s.r[2],
                        s.r[3],
                        s.u
                    ])?;
                }
            }
        }
        txn.commit()?;
    }
    Ok(n as f64 / t0.elapsed().as_secs_f64())
}

fn stats(v: &mut [f64]) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[0], v[v.len() - 1])
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let total: usize = args
        .next()
        .map(|a| a.parse())
        .transpose()?
        .unwrap_or(2_000_000);
    let rounds: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(3);
    let base = std::env::temp_dir().join(format!("pendulab-store-bench-{}", std::process::id()));
    let (mut new, mut old) = (Vec::new(), Vec::new());
    for round in 0..rounds {
        let dir = base.join(format!("batch{round}"));
        new.push(batch_rows(&dir, total)?);
        let _ = std::fs::remove_dir_all(&dir);
        let dir = base.join(format!("rows{round}"));
        old.push(sample_rows(&dir, total)?);
        let _ = std::fs::remove_dir_all(&dir);
        eprintln!(
            "round {round}: batch rows {:.0}/s, sample rows {:.0}/s",
            new[round], old[round]
        );
    }
    let _ = std::fs::remove_dir_all(&base);
    let (nm, nlo, nhi) = stats(&mut new);
    let (om, olo, ohi) = stats(&mut old);
    println!("store_bench: {total} samples a round, {rounds} rounds, {RUNS} interleaved runs of {BATCH}-sample batches");
    println!("| layout | samples/s (median) | min | max | sessions at 1 kHz |");
    println!("|---|---|---|---|---|");
    println!(
        "| batch rows (blob per batch) | {nm:.0} | {nlo:.0} | {nhi:.0} | {:.0} |",
        nm / 1000.0
    );
    println!(
        "| sample rows (before) | {om:.0} | {olo:.0} | {ohi:.0} | {:.0} |",
        om / 1000.0
    );
    println!("ratio of medians: {:.1}x", nm / om);
    Ok(())
}
