//! The page, its script and its style, embedded in the binary: no build
//! step, no file to install, no request to another host.

/// `GET /`.
pub const INDEX_HTML: &str = include_str!("assets/index.html");
/// `GET /app.js`: plain JavaScript, the plots on canvas.
pub const APP_JS: &str = include_str!("assets/app.js");
/// `GET /style.css`.
pub const STYLE_CSS: &str = include_str!("assets/style.css");
