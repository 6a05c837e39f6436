//! Errors of the DBC layer: loading (with file and line) and the codec.

use std::fmt;
use std::path::PathBuf;

/// A DBC file could not be loaded. Every variant names the file; syntax and
/// semantic errors also name the line (1-based) where it can be located.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The file could not be read at all.
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The text is not valid DBC syntax.
    #[error("{}:{line}:{column}: DBC syntax error: {message}", path.display())]
    Syntax {
        path: PathBuf,
        line: usize,
        column: usize,
        message: String,
    },
    /// The text parses but describes something impossible (a signal outside its
    /// message, an unknown multiplexor, a duplicate frame ID...).
    #[error("{}:{}: {message}", path.display(), LineDisplay(*line))]
    Invalid {
        path: PathBuf,
        /// 1-based line, `None` where the parser gave no position and the
        /// construct could not be found in the text.
        line: Option<usize>,
        message: String,
    },
}

struct LineDisplay(Option<usize>);

impl fmt::Display for LineDisplay {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(l) => write!(f, "{l}"),
            None => f.write_str("?"),
        }
    }
}

/// Encoding or decoding one frame failed. The frame is never partially
/// produced: an error means no bytes.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodecError {
    #[error("message {message}: payload has {got} bytes, the DBC says {expected}")]
    Length {
        message: String,
        expected: usize,
        got: usize,
    },
    #[error("message {message} has no signal {signal}")]
    UnknownSignal { message: String, signal: String },
    #[error(
        "signal {signal}: value {value} is outside the raw range {min}..={max} of its {bits} bits"
    )]
    RawOutOfRange {
        signal: String,
        value: String,
        min: i128,
        max: i128,
        bits: u16,
    },
    #[error("signal {signal}: value {value} is outside its physical range [{min}, {max}]")]
    PhysOutOfRange {
        signal: String,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("signal {signal}: value {value} is not a finite number")]
    NotFinite { signal: String, value: f64 },
    #[error("signal {signal}: factor is zero, no raw value gives {value}")]
    ZeroFactor { signal: String, value: f64 },
    #[error("message {message} cannot be used: {problem}")]
    Unusable { message: String, problem: String },
    #[error(
        "message {message}: signal {signal} is multiplexed by {multiplexor}, which is missing or selects another branch"
    )]
    InactiveSignal {
        message: String,
        signal: String,
        multiplexor: String,
    },
    #[error("signal {signal}: no value given and no start value defined")]
    MissingSignal { signal: String },
    #[error("signal {signal}: {text:?} is neither a number nor one of its value names")]
    UnknownChoice { signal: String, text: String },
    #[error("no message named {0}")]
    UnknownMessage(String),
}
