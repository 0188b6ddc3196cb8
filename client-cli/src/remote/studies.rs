//! A study on the server, followed to its end: `POST /api/v1/studies`, then its progress
//! polled into a bar until it is final (the study and benchmark commands' server half).

use std::time::Duration;

use anyhow::Context as _;
use pendulab_protocol::study::{StudyInfo, StudyRequest};

use crate::remote::client::{seg, Remote};
use crate::CliError;

/// How often a study's progress is asked for: a bar a person reads, not a figure.
const POLL: Duration = Duration::from_millis(500);

/// Posts `req`, follows it with a bar counting `unit`s (none when `quiet`), and returns
/// the study as it ended with its path (`/api/v1/studies/ID`) for the results.
pub fn follow(
    r: &Remote,
    req: &StudyRequest,
    what: &str,
    unit: &str,
    quiet: bool,
) -> Result<(StudyInfo, String), CliError> {
    let body = serde_json::to_value(req).context("the study as JSON")?;
    let info: StudyInfo = r.post("/api/v1/studies", &body)?.parse("study")?;
    let path = format!("/api/v1/studies/{}", seg(&info.id));
    let bar = crate::remote::progress::bar(
        if quiet { 0 } else { info.progress.total },
        &format!("{{spinner}} {what} on the server [{{bar:40}}] {{pos}}/{{len}} {unit}  {{msg}}"),
    );
    let end = loop {
        let now: StudyInfo = r.get(&path)?.parse("study")?;
        bar.set_position(now.progress.done);
        bar.set_message(match now.progress.eta_s {
            Some(eta) => format!("{:.1} {unit}/s  ETA {eta:.0} s", now.progress.points_per_s),
            None => now.progress.state.as_str().to_string(),
        });
        if now.progress.state.is_final() {
            break now;
        }
        std::thread::sleep(POLL);
    };
    bar.finish_and_clear();
    Ok((end, path))
}
