//! Timing distributions shared by the loop's statistics and the external controller's.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Percentiles of a duration distribution, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Percentiles {
    /// Median (µs).
    pub p50: f64,
    /// 99th percentile (µs).
    pub p99: f64,
    /// Largest seen (µs).
    pub max: f64,
}
