//! The dashboard as the real binary serves it: the page and its modules embedded, each with
//! its media type and the strict policy, outside the API (no token needed to load it).

use pendulab_test_support::{Server, StatusCode, TempDir};

use crate::serial;

#[test]
fn the_dashboard_is_served_from_the_binary_with_a_strict_policy() {
    let _s = serial();
    let dir = TempDir::new("web").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let page = srv.get("/").unwrap();
    let (status, headers) = (page.status(), page.headers().clone());
    let html = page.text().unwrap();
    assert_eq!(status, StatusCode::OK, "GET /: {html}");
    let csp = headers["content-security-policy"]
        .to_str()
        .unwrap()
        .to_string();
    assert!(
        csp.contains("default-src 'none'") && csp.contains("script-src 'self'"),
        "{csp}"
    );
    assert!(!csp.contains("unsafe"), "{csp}");
    assert_eq!(headers["x-content-type-options"], "nosniff");
    assert!(html.contains("/assets/js/main.js"), "{html}");

    for (path, ty) in [
        ("/assets/js/main.js", "text/javascript; charset=utf-8"),
        ("/assets/style.css", "text/css; charset=utf-8"),
        (
            "/assets/vendor/uplot/uPlot.esm.js",
            "text/javascript; charset=utf-8",
        ),
        ("/assets/vendor/uplot/LICENSE", "text/plain; charset=utf-8"),
    ] {
        let r = srv.get(path).unwrap();
        assert_eq!(r.status(), StatusCode::OK, "{path}");
        assert_eq!(r.headers()["content-type"], ty, "{path}");
        assert_eq!(r.headers()["cache-control"], "no-cache", "{path}");
        assert!(r.headers().contains_key("etag"), "{path}");
    }
    // The web routes are not API operations: an unknown asset is the page's 404, and the
    // API's unknown routes still answer with the API's problem document.
    assert_eq!(
        srv.get("/assets/nope.js").unwrap().status(),
        StatusCode::NOT_FOUND
    );
    let api = srv.get("/api/v1/nope").unwrap();
    assert_eq!(api.status(), StatusCode::NOT_FOUND);
    assert!(api.text().unwrap().contains("(no such route)"));
}
