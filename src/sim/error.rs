//! Why an offline run could not start.

use std::path::PathBuf;

use crate::peers::engine::EngineError;
use crate::tcu::TcuError;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Tcu(#[from] TcuError),
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// A scenario file that does not parse; `line` is 1-based.
    #[error("{}:{line}: {problem}", path.display())]
    Syntax {
        path: PathBuf,
        line: usize,
        problem: String,
    },
    /// A scenario whose values do not hold; the problem names the key.
    #[error("{}: {problem}", path.display())]
    Invalid { path: PathBuf, problem: String },
}
