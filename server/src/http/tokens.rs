//! Token management (`/api/v1/tokens`, admin only) and the caller's own identity
//! (`/api/v1/whoami`). Each handler only translates to [`pendulab_lab::tokens::Tokens`].

use axum::extract::State;
use axum::http::{Method, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get, post};
use axum::{Extension, Json};
use pendulab_lab::access::Principal;
use pendulab_protocol::access::{CreateToken, TokenList, WhoAmI};

use super::auth::Caller;
use super::problem::{ApiError, ApiJson, PathParam};
use super::routes::Api;
use super::state::AppState;

type ApiResult<T> = Result<T, ApiError>;

/// Registers the token routes and `whoami` on `api`.
pub(super) fn routes(api: Api) -> Api {
    api.add(Method::POST, "/api/v1/tokens", post(create))
        .add(Method::GET, "/api/v1/tokens", get(list))
        .add(Method::DELETE, "/api/v1/tokens/{id}", delete(revoke))
        .add(Method::GET, "/api/v1/whoami", get(whoami))
}

/// The identified caller of a route whose rule demands one.
pub(super) fn principal(caller: &Caller) -> ApiResult<Principal> {
    caller.0.clone().ok_or_else(|| ApiError::Denied {
        status: StatusCode::UNAUTHORIZED,
        detail: "this needs a token: send 'Authorization: Bearer <token>'".into(),
    })
}

async fn create(
    State(st): State<AppState>,
    ApiJson(req): ApiJson<CreateToken>,
) -> ApiResult<Response> {
    let lab = st.lab.clone();
    // One SQLite write.
    let created = tokio::task::spawn_blocking(move || lab.tokens.create(&req))
        .await
        .map_err(|e| ApiError::internal(format!("token task: {e}")))??;
    Ok((StatusCode::CREATED, Json(created)).into_response())
}

async fn list(State(st): State<AppState>) -> Json<TokenList> {
    Json(TokenList {
        tokens: st.lab.tokens.list(),
    })
}

async fn revoke(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<StatusCode> {
    let lab = st.lab.clone();
    tokio::task::spawn_blocking(move || lab.tokens.revoke(&id))
        .await
        .map_err(|e| ApiError::internal(format!("token task: {e}")))??;
    Ok(StatusCode::NO_CONTENT)
}

async fn whoami(
    State(st): State<AppState>,
    Extension(caller): Extension<Caller>,
) -> ApiResult<Json<WhoAmI>> {
    let who = principal(&caller)?;
    Ok(Json(WhoAmI {
        name: who.name,
        role: who.role,
        auth: st.auth.options().enabled,
    }))
}
