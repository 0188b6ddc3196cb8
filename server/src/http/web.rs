//! The web dashboard: `web/index.html` at `/` and `web/assets/…` at `/assets/…`, embedded in
//! the binary by `build.rs` (no files on disk, no CDN, no network at run time).
//!
//! Every answer carries a strict `Content-Security-Policy` (scripts, styles, images and
//! connections from this origin only; no inline script or style, no framing), `nosniff`,
//! and `Cache-Control: no-cache` with a strong `ETag`: a browser revalidates each file and
//! gets `304 Not Modified` until the server is upgraded, so a new build is never masked
//! by a stale cache. These routes are pages, not API operations: they are not in the
//! OpenAPI document, and they sit outside the API's layers (the page must load before a
//! token is entered; it holds no secret).
//!
//! The page itself (`/`) may also connect to the other sites of the zenoh network: its
//! `connect-src` lists the origin of every URL the nodes advertise on `pendulab/*/info`,
//! asked when the page is served, so the Sites view can send a command to the node that
//! owns a session, with that node's token (the owning node's `--allowed-origins` decides
//! whether it answers).

use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;

use crate::zenoh_link::sites::SitesView;

/// One embedded file.
pub struct Asset {
    /// Its path under `web/` (`index.html`, `assets/js/main.js`).
    pub path: &'static str,
    /// Its bytes.
    pub bytes: &'static [u8],
    /// A strong ETag, quoted, from a hash of the bytes.
    pub etag: &'static str,
}

include!(concat!(env!("OUT_DIR"), "/web_assets.rs"));

/// The policy of every asset, and of the page off zenoh: nothing from another origin,
/// nothing inline. `connect-src 'self'` also admits this origin's `ws:` stream (CSP level 3).
pub const CONTENT_SECURITY_POLICY: &str = "default-src 'none'; script-src 'self'; \
     style-src 'self'; img-src 'self'; font-src 'self'; connect-src 'self'; \
     manifest-src 'self'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'; \
     object-src 'none'";

/// [`CONTENT_SECURITY_POLICY`] with `origins` added to `connect-src` (each one that
/// [`origin_of`] made, so no value can end the directive or add another).
pub fn policy_connecting_to(origins: &[String]) -> String {
    let mut connect = String::from("connect-src 'self'");
    for o in origins {
        connect.push(' ');
        connect.push_str(o);
    }
    CONTENT_SECURITY_POLICY.replacen("connect-src 'self'", &connect, 1)
}

/// The origin (`scheme://host[:port]`, lower case) of an http(s) URL whose authority is a
/// plain host name or address and port; `None` for anything else (user info, a scheme other
/// than http or https, a character a CSP source cannot hold).
pub fn origin_of(url: &str) -> Option<String> {
    let (scheme, rest) = url.split_once("://")?;
    if scheme != "http" && scheme != "https" {
        return None;
    }
    let authority = rest.split('/').next().unwrap_or_default();
    let plain = authority
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | ':' | '[' | ']'));
    (!authority.is_empty() && plain)
        .then(|| format!("{scheme}://{}", authority.to_ascii_lowercase()))
}

/// The media type of a file by its extension (a vendored `LICENSE` has none: text); `None`
/// for one the table does not know (a unit test keeps every embedded file known).
pub fn content_type(path: &str) -> Option<&'static str> {
    let name = path.rsplit('/').next().unwrap_or(path);
    let Some((_, ext)) = name.rsplit_once('.') else {
        return (name == "LICENSE").then_some("text/plain; charset=utf-8");
    };
    Some(match ext {
        "html" => "text/html; charset=utf-8",
        "js" | "mjs" => "text/javascript; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "json" => "application/json",
        "svg" => "image/svg+xml",
        "png" => "image/png",
        "ico" => "image/x-icon",
        "txt" | "md" => "text/plain; charset=utf-8",
        "woff2" => "font/woff2",
        _ => return None,
    })
}

/// The embedded file at `path` (under `web/`), if any.
pub fn find(path: &str) -> Option<&'static Asset> {
    ASSETS.iter().find(|a| a.path == path)
}

/// The dashboard's routes: `GET /` and `GET /assets/{*path}` (HEAD too); `sites` (the
/// node's zenoh view, `None` off zenoh) gives the page's other origins.
pub fn router(sites: Option<SitesView>) -> Router {
    Router::new()
        .route("/", get(index))
        .route("/assets/{*path}", get(asset))
        .with_state(sites)
}

async fn index(State(sites): State<Option<SitesView>>, headers: HeaderMap) -> Response {
    let policy = match sites {
        Some(view) => policy_connecting_to(&site_origins(&view).await),
        None => CONTENT_SECURITY_POLICY.to_string(),
    };
    serve("index.html", &headers, &policy)
}

/// The origins of the URLs the nodes advertise, sorted; none when zenoh does not answer
/// (the page still works on its own node).
async fn site_origins(view: &SitesView) -> Vec<String> {
    let urls = view.urls().await.unwrap_or_else(|e| {
        tracing::debug!(error = %e, "the page's CSP names no other site");
        Vec::new()
    });
    let mut origins: Vec<String> = urls.iter().filter_map(|u| origin_of(u)).collect();
    origins.sort();
    origins.dedup();
    origins
}

async fn asset(Path(path): Path<String>, headers: HeaderMap) -> Response {
    serve(&format!("assets/{path}"), &headers, CONTENT_SECURITY_POLICY)
}

/// Answers one file: 200 with its bytes, 304 when the client holds this version, 404 when
/// there is no such file (the lookup is an exact match in the embedded table, so `..` or a
/// path outside `web/` can only miss).
fn serve(path: &str, headers: &HeaderMap, policy: &str) -> Response {
    let (Some(a), Some(ct)) = (find(path), content_type(path)) else {
        return (
            StatusCode::NOT_FOUND,
            security_headers(policy),
            [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
            "no such page or asset\n",
        )
            .into_response();
    };
    let fresh = headers
        .get_all(header::IF_NONE_MATCH)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|t| t.trim() == a.etag || t.trim() == "*");
    let cache = [
        (header::ETAG, HeaderValue::from_static(a.etag)),
        (header::CACHE_CONTROL, HeaderValue::from_static("no-cache")),
    ];
    if fresh {
        return (StatusCode::NOT_MODIFIED, security_headers(policy), cache).into_response();
    }
    (
        security_headers(policy),
        cache,
        [(header::CONTENT_TYPE, HeaderValue::from_static(ct))],
        a.bytes,
    )
        .into_response()
}

fn security_headers(policy: &str) -> [(header::HeaderName, HeaderValue); 4] {
    // Every policy is the constant plus origins that `origin_of` made: visible ASCII.
    let policy = HeaderValue::from_str(policy)
        .unwrap_or_else(|_| HeaderValue::from_static(CONTENT_SECURITY_POLICY));
    [
        (header::CONTENT_SECURITY_POLICY, policy),
        (
            header::X_CONTENT_TYPE_OPTIONS,
            HeaderValue::from_static("nosniff"),
        ),
        (
            header::REFERRER_POLICY,
            HeaderValue::from_static("no-referrer"),
        ),
        (header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY")),
    ]
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use axum::body::Body;
    use axum::http::Request;
    use tower::ServiceExt as _;

    #[test]
    fn every_embedded_file_has_a_media_type_and_the_page_its_modules() {
        for a in ASSETS {
            assert!(content_type(a.path).is_some(), "{}: unknown type", a.path);
        }
        let index = std::str::from_utf8(find("index.html").expect("index").bytes).unwrap();
        // Every local script or stylesheet the page names is embedded.
        for part in index.split(['"', '\'']) {
            if let Some(p) = part.strip_prefix("/assets/") {
                assert!(
                    find(&format!("assets/{p}")).is_some(),
                    "{part} not embedded"
                );
            }
        }
        assert!(find("assets/vendor/uplot/LICENSE").is_some());
        // Every module a script imports (`from './x.js'`) is embedded too.
        for a in ASSETS.iter().filter(|a| a.path.ends_with(".js")) {
            let text = std::str::from_utf8(a.bytes).unwrap();
            let dir = a.path.rsplit_once('/').map_or("", |(d, _)| d);
            for spec in text
                .split(" from '")
                .skip(1)
                .filter_map(|r| r.split('\'').next())
            {
                let mut parts: Vec<&str> = dir.split('/').collect();
                for seg in spec.split('/') {
                    match seg {
                        "." => {}
                        ".." => {
                            parts.pop();
                        }
                        s => parts.push(s),
                    }
                }
                let target = parts.join("/");
                assert!(
                    find(&target).is_some(),
                    "{} imports {spec}: {target} not embedded",
                    a.path
                );
            }
        }
        // The policy forbids inline code, so the page carries none.
        assert!(!index.contains("<script>") && !index.contains("style="));
    }

    #[test]
    fn site_origins_are_plain_http_origins_and_extend_connect_src_only() {
        for (url, origin) in [
            ("http://127.0.0.1:8081", Some("http://127.0.0.1:8081")),
            (
                "https://Rig-B.lab.example/pendulab",
                Some("https://rig-b.lab.example"),
            ),
            ("http://[::1]:8080", Some("http://[::1]:8080")),
            ("ftp://rig-b", None),
            ("http://user@rig-b", None),
            ("http://rig-b; script-src *", None),
            ("http://", None),
            ("rig-b:8080", None),
        ] {
            assert_eq!(origin_of(url).as_deref(), origin, "{url}");
        }
        assert_eq!(policy_connecting_to(&[]), CONTENT_SECURITY_POLICY);
        let p = policy_connecting_to(&["http://a:1".into(), "https://b".into()]);
        assert!(
            p.contains("connect-src 'self' http://a:1 https://b;"),
            "{p}"
        );
        assert_eq!(
            p.replace(" http://a:1 https://b", ""),
            CONTENT_SECURITY_POLICY
        );
    }

    async fn get(path: &str, etag: Option<&str>) -> Response {
        let mut req = Request::get(path);
        if let Some(e) = etag {
            req = req.header(header::IF_NONE_MATCH, e);
        }
        router(None)
            .oneshot(req.body(Body::empty()).unwrap())
            .await
            .unwrap()
    }

    #[tokio::test]
    async fn pages_carry_their_type_policy_and_cache_validator() {
        let r = get("/", None).await;
        assert_eq!(r.status(), StatusCode::OK);
        let h = r.headers();
        assert_eq!(h[header::CONTENT_TYPE], "text/html; charset=utf-8");
        assert_eq!(h[header::CONTENT_SECURITY_POLICY], CONTENT_SECURITY_POLICY);
        assert_eq!(h[header::CACHE_CONTROL], "no-cache");
        let etag = h[header::ETAG].to_str().unwrap().to_string();
        assert_eq!(
            get("/", Some(&etag)).await.status(),
            StatusCode::NOT_MODIFIED
        );
        assert_eq!(get("/", Some("\"other\"")).await.status(), StatusCode::OK);

        let js = ASSETS
            .iter()
            .find(|a| a.path.ends_with(".js"))
            .expect("a script");
        let r = get(&format!("/{}", js.path), None).await;
        assert_eq!(r.status(), StatusCode::OK);
        assert_eq!(
            r.headers()[header::CONTENT_TYPE],
            "text/javascript; charset=utf-8"
        );
        for missing in [
            "/assets/nope.js",
            "/assets/../Cargo.toml",
            "/assets/%2e%2e/build.rs",
            "/index.html/x",
        ] {
            assert_eq!(
                get(missing, None).await.status(),
                StatusCode::NOT_FOUND,
                "{missing}"
            );
        }
    }
}
