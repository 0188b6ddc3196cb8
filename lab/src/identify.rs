//! Identification jobs: a recorded run's base parameters fitted on a thread of its own,
//! with progress and cancel, the last results kept in memory for their clients.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use pendulab_control::identify::{identify, IdentifyError, Trajectory};
use pendulab_protocol::identify::{IdentifyJob, IdentifyOptions, JobState, Refusal};
use pendulab_protocol::{PendulumParams, Sample};

use crate::error::LabError;

/// Jobs fitting at once; one more is refused (429) until one ends.
pub const JOBS_AT_ONCE: usize = 2;
/// Ended jobs kept for their clients to read, oldest dropped first.
pub const KEEP: usize = 32;

/// How a job ended.
#[derive(Debug, Clone)]
enum Outcome {
    Done(Box<pendulab_protocol::identify::Identification>),
    Failed(String, Vec<Refusal>),
    Cancelled,
}

#[derive(Debug)]
struct Job {
    id: String,
    run_id: String,
    options: IdentifyOptions,
    /// f64 bits of the fraction done.
    progress: AtomicU64,
    cancel: AtomicBool,
    outcome: Mutex<Option<Outcome>>,
    thread: Mutex<Option<JoinHandle<()>>>,
}

impl Job {
    fn doc(&self) -> IdentifyJob {
        let outcome = self.outcome.lock().map(|o| o.clone()).unwrap_or(None);
        let (state, result, error, refused) = match outcome {
            None => (JobState::Running, None, None, Vec::new()),
            Some(Outcome::Done(r)) => (JobState::Done, Some(*r), None, Vec::new()),
            Some(Outcome::Failed(e, r)) => (JobState::Failed, None, Some(e), r),
            Some(Outcome::Cancelled) => (JobState::Cancelled, None, None, Vec::new()),
        };
        IdentifyJob {
            id: self.id.clone(),
            run_id: self.run_id.clone(),
            state,
            progress: f64::from_bits(self.progress.load(Ordering::Relaxed)),
            options: self.options.clone(),
            result,
            error,
            refused,
        }
    }

    fn running(&self) -> bool {
        self.outcome.lock().map(|o| o.is_none()).unwrap_or(false)
    }
}

/// The identification jobs of a lab.
#[derive(Debug, Default)]
pub struct IdentifyJobs {
    jobs: Mutex<VecDeque<Arc<Job>>>,
    closed: AtomicBool,
}

/// A run's samples as a trajectory: the measured angles y (what a rig's encoders gave),
/// the torque u at O; the joint at A is passive.
pub fn columns_of(samples: &[Sample]) -> [Vec<f64>; 4] {
    let mut out: [Vec<f64>; 4] = Default::default();
    for s in samples {
        out[0].push(s.t);
        out[1].push(s.y[0]);
        out[2].push(s.y[1]);
        out[3].push(s.u);
    }
    out
}

/// The refusals of a failed fit, as field errors (`run` for the run as a whole).
pub fn refusals(e: &IdentifyError) -> Vec<Refusal> {
    match e {
        IdentifyError::NotExcited(list) => list
            .iter()
            .map(|(n, why)| Refusal {
                field: n.clone(),
                message: why.clone(),
            })
            .collect(),
        other => vec![Refusal {
            field: "run".into(),
            message: other.to_string(),
        }],
    }
}

impl IdentifyJobs {
    /// Starts fitting `cols` (t, θ1, θ2, u1) and optionally u2 against `prior`.
    pub fn start(
        &self,
        run_id: &str,
        prior: PendulumParams,
        cols: [Vec<f64>; 4],
        u2: Option<Vec<f64>>,
        options: IdentifyOptions,
    ) -> Result<IdentifyJob, LabError> {
        if self.closed.load(Ordering::Acquire) {
            return Err(LabError::Unavailable("the lab is shutting down".into()));
        }
        let mut jobs = self.jobs.lock().map_err(|_| poisoned())?;
        if jobs.iter().filter(|j| j.running()).count() >= JOBS_AT_ONCE {
            return Err(LabError::Limit(format!(
                "{JOBS_AT_ONCE} identifications are running already; retry when one ends"
            )));
        }
        let job = Arc::new(Job {
            id: uuid::Uuid::new_v4().to_string(),
            run_id: run_id.to_string(),
            options: options.clone(),
            progress: AtomicU64::new(0f64.to_bits()),
            cancel: AtomicBool::new(false),
            outcome: Mutex::new(None),
            thread: Mutex::new(None),
        });
        let worker = job.clone();
        let handle = std::thread::Builder::new()
            .name("identify".into())
            .spawn(move || {
                let [t, th1, th2, u1] = &cols;
                let traj = Trajectory {
                    t,
                    theta1: th1,
                    theta2: th2,
                    u1,
                    u2: u2.as_deref(),
                };
                let fit = identify(&traj, &prior, &options, &mut |f| {
                    worker.progress.store(f.to_bits(), Ordering::Relaxed);
                    !worker.cancel.load(Ordering::Relaxed)
                });
                let outcome = match fit {
                    Ok(r) => Outcome::Done(Box::new(r)),
                    Err(IdentifyError::Cancelled) => Outcome::Cancelled,
                    Err(e) => Outcome::Failed(e.to_string(), refusals(&e)),
                };
                if let Ok(mut o) = worker.outcome.lock() {
                    *o = Some(outcome);
                }
            })
            .map_err(|e| LabError::Internal(format!("identify thread: {e}")))?;
        if let Ok(mut t) = job.thread.lock() {
            *t = Some(handle);
        }
        let doc = job.doc();
        jobs.push_back(job);
        // The oldest ended jobs make room; running ones are never dropped.
        while jobs.len() > KEEP {
            match jobs.iter().position(|j| !j.running()) {
                Some(i) => {
                    if let Some(old) = jobs.remove(i) {
                        join(&old);
                    }
                }
                None => break,
            }
        }
        Ok(doc)
    }

    fn find(&self, id: &str) -> Result<Arc<Job>, LabError> {
        let jobs = self.jobs.lock().map_err(|_| poisoned())?;
        jobs.iter()
            .find(|j| j.id == id)
            .cloned()
            .ok_or_else(|| LabError::NotFound {
                what: "identification",
                id: id.into(),
            })
    }

    /// A job's document.
    pub fn get(&self, id: &str) -> Result<IdentifyJob, LabError> {
        Ok(self.find(id)?.doc())
    }

    /// Asks a running job to stop; it ends `cancelled` at its next progress point. An
    /// ended job is left as it is.
    pub fn cancel(&self, id: &str) -> Result<IdentifyJob, LabError> {
        let job = self.find(id)?;
        job.cancel.store(true, Ordering::Relaxed);
        join(&job);
        Ok(job.doc())
    }

    /// Waits for a job to end (a fit takes well under a second).
    pub fn wait(&self, id: &str) -> Result<IdentifyJob, LabError> {
        let job = self.find(id)?;
        join(&job);
        Ok(job.doc())
    }

    /// Cancels every running job and joins its thread; later starts are refused.
    pub fn shutdown(&self) {
        self.closed.store(true, Ordering::Release);
        let jobs: Vec<Arc<Job>> = match self.jobs.lock() {
            Ok(j) => j.iter().cloned().collect(),
            Err(_) => return,
        };
        for j in &jobs {
            j.cancel.store(true, Ordering::Relaxed);
        }
        for j in &jobs {
            join(j);
        }
    }
}

fn join(job: &Job) {
    let handle = job.thread.lock().ok().and_then(|mut t| t.take());
    if let Some(h) = handle {
        if h.join().is_err() {
            if let Ok(mut o) = job.outcome.lock() {
                *o = Some(Outcome::Failed("the fit panicked".into(), Vec::new()));
            }
        }
    }
}

fn poisoned() -> LabError {
    LabError::Internal("the identification jobs' lock is poisoned".into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn at_rest(n: usize) -> [Vec<f64>; 4] {
        [
            (0..n).map(|k| k as f64 * 1e-3).collect(),
            vec![-PI / 2.0; n],
            vec![-PI / 2.0; n],
            vec![0.0; n],
        ]
    }

    #[test]
    fn a_failed_fit_keeps_its_refusals_and_the_job_can_be_read_back() {
        let jobs = IdentifyJobs::default();
        let job = jobs
            .start(
                "r1",
                PendulumParams::default(),
                at_rest(3000),
                None,
                IdentifyOptions::default(),
            )
            .unwrap();
        let done = jobs.wait(&job.id).unwrap();
        assert_eq!(done.state, JobState::Failed);
        assert!(done.refused.iter().any(|r| r.field == "M11"), "{done:?}");
        assert_eq!(jobs.get(&job.id).unwrap().state, JobState::Failed);
        assert!(matches!(jobs.get("nope"), Err(LabError::NotFound { .. })));
        jobs.shutdown();
        assert!(matches!(
            jobs.start(
                "r2",
                PendulumParams::default(),
                at_rest(10),
                None,
                IdentifyOptions::default()
            ),
            Err(LabError::Unavailable(_))
        ));
    }
}
