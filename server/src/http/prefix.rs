//! Shortened ids in paths: `/api/v1/runs/3db1ed41` is the run whose id starts so, as the
//! dashboard and the CLI's tables show it. The lab decides what a prefix means
//! ([`pendulab_lab::ids`]); this layer only rewrites the path before routing, so every
//! handler, the auth check and the logs see the full id.

use axum::extract::{Request, State};
use axum::http::Uri;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use pendulab_lab::ids::IdKind;

use super::auth;
use super::problem::ApiError;
use super::state::AppState;

/// The resource kind and the byte range of the id in `path`, for the routes whose first
/// segment after the collection is an id.
fn id_segment(path: &str) -> Option<(IdKind, std::ops::Range<usize>)> {
    const COLLECTIONS: [(&str, IdKind); 4] = [
        ("/api/v1/sessions/", IdKind::Session),
        ("/api/v1/runs/", IdKind::Run),
        ("/api/v1/studies/", IdKind::Study),
        ("/api/v1/devices/", IdKind::Device),
    ];
    COLLECTIONS.iter().find_map(|(head, kind)| {
        let rest = path.strip_prefix(head)?;
        let len = rest.find('/').unwrap_or(rest.len());
        Some((*kind, head.len()..head.len() + len))
    })
}

/// The middleware: a unique prefix becomes its full id, an ambiguous one a 409 naming
/// the candidates; anything else goes on as it came.
pub async fn resolve(State(st): State<AppState>, mut req: Request, next: Next) -> Response {
    let path = req.uri().path();
    let Some((kind, range)) = id_segment(path) else {
        return next.run(req).await;
    };
    let text = path[range.clone()].to_string();
    if !pendulab_lab::ids::is_prefix(&text) || !auth::may_read(&st.auth, &st.lab, req.headers()) {
        return next.run(req).await;
    }
    match st.lab.resolve_id(kind, &text).await {
        Ok(Some(full)) => {
            let uri = req.uri();
            let mut rewritten = format!("{}{}{}", &path[..range.start], full, &path[range.end..]);
            if let Some(q) = uri.query() {
                rewritten.push('?');
                rewritten.push_str(q);
            }
            match rewritten.parse::<Uri>() {
                Ok(u) => *req.uri_mut() = u,
                Err(e) => {
                    return ApiError::internal(format!("rewriting {path}: {e}")).into_response()
                }
            }
            next.run(req).await
        }
        Ok(None) => next.run(req).await,
        Err(e) => ApiError::from(e).into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_id_is_the_segment_after_its_collection() {
        let (kind, r) = id_segment("/api/v1/runs/3db1ed41/samples").expect("a run");
        assert_eq!(kind, IdKind::Run);
        assert_eq!(&"/api/v1/runs/3db1ed41/samples"[r], "3db1ed41");
        let (kind, r) = id_segment("/api/v1/sessions/abcd").expect("a session");
        assert_eq!(
            (kind, &"/api/v1/sessions/abcd"[r]),
            (IdKind::Session, "abcd")
        );
        assert!(id_segment("/api/v1/runs").is_none());
        assert!(id_segment("/api/v1/presets/table1").is_none());
        assert!(id_segment("/healthz").is_none());
    }
}
