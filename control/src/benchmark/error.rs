//! The benchmark's own error type: bad trajectories, bad CSV, unknown boards, run outcomes
//! that do not belong to a board.

/// What can go wrong when building, reading or scoring a RealAIGym trajectory or run set.
#[derive(Debug, thiserror::Error)]
pub enum BenchmarkError {
    /// A trajectory needs two rows: every metric sums over the N − 1 intervals.
    #[error("a trajectory needs at least 2 rows, got {0}")]
    TooFewRows(usize),
    /// A row holds a NaN or an infinity.
    #[error("row {row}: {field} is not finite")]
    NotFinite {
        /// Row index k.
        row: usize,
        /// The column (`time`, `pos1`, …).
        field: &'static str,
    },
    /// Times must increase strictly, or Δt_k ≤ 0 and the success rule t_su < t_{N−1}
    /// mean nothing.
    #[error("row {row}: time {t_s} s does not increase past {prev_s} s")]
    TimeNotIncreasing {
        /// Row index k.
        row: usize,
        /// t_k.
        t_s: f64,
        /// t_{k−1}.
        prev_s: f64,
    },
    /// A CSV line that is not a row of numbers in the header's shape.
    #[error("CSV line {line}: {reason}")]
    Csv {
        /// 1-based line number (the header is line 1).
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// The header lacks a column RealAIGym's scorer reads.
    #[error("CSV header lacks column `{0}`")]
    MissingColumn(&'static str),
    /// The reader failed.
    #[error("reading CSV: {0}")]
    Io(#[from] std::io::Error),
    /// A board name that is not one of the four.
    #[error("unknown board `{name}`; valid boards: {valid}")]
    UnknownBoard {
        /// The name as given.
        name: String,
        /// The valid names, comma-separated.
        valid: String,
    },
    /// A performance board asked for robustness scores, or the other way round.
    #[error("board {board} is scored by {scored_by}, not {asked}")]
    WrongScoring {
        /// The board's name.
        board: &'static str,
        /// How the board is scored.
        scored_by: &'static str,
        /// What was asked of it.
        asked: &'static str,
    },
    /// Run outcomes that are not exactly the board's runs, each once.
    #[error("run outcomes for board {board}: {reason}")]
    Outcomes {
        /// The board's name.
        board: &'static str,
        /// The first mismatch found.
        reason: String,
    },
}
