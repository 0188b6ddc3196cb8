//! The route table: the axum router and the list of (method, path) it registered, which
//! the OpenAPI document is checked against. Each handlers' module adds its own routes.

use axum::http::Method;
use axum::routing::MethodRouter;
use axum::Router;

use super::state::AppState;

/// The router plus the list of (method, path) it registered, for the OpenAPI check.
pub struct Api {
    router: Router<AppState>,
    /// Every registered route, as `METHOD path`.
    pub routes: Vec<(String, String)>,
}

impl Api {
    /// An empty table.
    pub fn new() -> Api {
        Api {
            router: Router::new(),
            routes: Vec::new(),
        }
    }

    /// Serves `handler` at `method path`, and lists it.
    pub fn add(mut self, method: Method, path: &str, handler: MethodRouter<AppState>) -> Self {
        self.routes.push((method.to_string(), path.to_string()));
        self.router = self.router.route(path, handler);
        self
    }

    /// Adds the routes `more` adds (a handlers' module's own table).
    pub fn with(self, more: impl FnOnce(Api) -> Api) -> Self {
        more(self)
    }

    /// The router, to be layered and served.
    pub fn into_router(self) -> Router<AppState> {
        self.router
    }
}

impl Default for Api {
    fn default() -> Self {
        Api::new()
    }
}
