//! The dashboard: the files under `web/`, embedded in the binary (`rust-embed`; in debug builds
//! they are read from disk, so editing them needs no rebuild).
//!
//! `GET /` answers `web/index.html`; `GET /web/{path}` (and its alias `/static/{path}`) answers
//! `web/{path}` with its content type. The page talks to the service only through the public
//! REST and WebSocket API.

use super::error::ApiError;
use axum::extract::Path;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use rust_embed::RustEmbed;

/// The files under `web/`.
#[derive(RustEmbed)]
#[folder = "web/"]
pub struct WebAssets;

/// `GET /`: the dashboard page.
pub async fn index(headers: HeaderMap) -> Result<Response, ApiError> {
    asset("index.html", &headers)
}

/// `GET /web/{*path}` and `GET /static/{*path}`: one file of the dashboard.
pub async fn file(Path(path): Path<String>, headers: HeaderMap) -> Result<Response, ApiError> {
    asset(&path, &headers)
}

/// The embedded file at `path` (relative to `web/`), or 404; `304` when the request's
/// `If-None-Match` names its current ETag.
fn asset(path: &str, request: &HeaderMap) -> Result<Response, ApiError> {
    let path = path.trim_start_matches('/');
    if path.split('/').any(|part| part == ".." || part.is_empty()) {
        return Err(ApiError::NotFound("no such file".into()));
    }
    let file = WebAssets::get(path).ok_or_else(|| ApiError::NotFound("no such file".into()))?;
    let mime = content_type(path, file.metadata.mimetype());
    let etag = format!("\"{}\"", hex(&file.metadata.sha256_hash()[..16]));
    let unchanged = request
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|tag| tag.trim() == etag));
    let mut response = if unchanged {
        StatusCode::NOT_MODIFIED.into_response()
    } else {
        file.data.into_response()
    };
    let headers = response.headers_mut();
    if let Ok(value) = HeaderValue::from_str(&mime) {
        headers.insert(header::CONTENT_TYPE, value);
    }
    if let Ok(value) = HeaderValue::from_str(&etag) {
        headers.insert(header::ETAG, value);
    }
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    headers.insert(header::X_CONTENT_TYPE_OPTIONS, HeaderValue::from_static("nosniff"));
    Ok(response)
}

/// The content type to send: JavaScript modules and text get an explicit charset.
fn content_type(path: &str, guessed: &str) -> String {
    let ext = path.rsplit('.').next().unwrap_or("");
    match ext {
        "js" | "mjs" => "text/javascript; charset=utf-8".into(),
        "html" => "text/html; charset=utf-8".into(),
        "css" => "text/css; charset=utf-8".into(),
        "json" => "application/json".into(),
        "svg" => "image/svg+xml".into(),
        "png" => "image/png".into(),
        "txt" | "md" => "text/plain; charset=utf-8".into(),
        _ if path.ends_with("LICENSE") => "text/plain; charset=utf-8".into(),
        _ => guessed.to_string(),
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn content_types_are_explicit() {
        assert_eq!(content_type("app.js", "x"), "text/javascript; charset=utf-8");
        assert_eq!(content_type("style.css", "x"), "text/css; charset=utf-8");
        assert_eq!(content_type("vendor/three/LICENSE", "x"), "text/plain; charset=utf-8");
        assert_eq!(content_type("a.woff2", "font/woff2"), "font/woff2");
    }

    #[test]
    fn index_is_embedded_and_traversal_refused() {
        assert!(WebAssets::get("index.html").is_some());
        let none = HeaderMap::new();
        assert!(asset("../Cargo.toml", &none).is_err());
        assert!(asset("vendor//x", &none).is_err());
        assert!(asset("missing.js", &none).is_err());
        let page = asset("index.html", &none).unwrap();
        assert_eq!(page.status(), StatusCode::OK);
        assert_eq!(page.headers()[header::CONTENT_TYPE], "text/html; charset=utf-8");
        let mut again = HeaderMap::new();
        again.insert(header::IF_NONE_MATCH, page.headers()[header::ETAG].clone());
        assert_eq!(asset("index.html", &again).unwrap().status(), StatusCode::NOT_MODIFIED);
    }
}
