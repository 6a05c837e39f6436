//! The plant's configurations kept between runs: the keys of the
//! configurations whose matrices a run built, in the order it needed them,
//! so that the next run of the same driveline and solver settings builds
//! them ahead of need ([`Solver::request_builds`](super::Solver::request_builds))
//! instead of renting the fine method until they are met again. Only keys
//! are kept, never matrices: a later run rebuilds each from its own
//! parameters, so a stale or edited list costs builds, never a wrong
//! trajectory. Pure: the text in and out; the daemon reads and writes it.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::SolverParams;
use crate::model::driveline::DrivelineParams;

/// The format this build writes and reads.
pub const FORMAT: u32 = 1;

/// A kept list of configurations (`plant-<id>.json`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeptConfigs {
    pub format: u32,
    /// [`settings_id`] of the settings the list was made with, 16 hex digits.
    pub settings: String,
    /// Configuration keys, the first needed first.
    pub keys: Vec<u64>,
}

/// Why a kept list cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum KeepError {
    #[error("{}:{line}:{column}: {msg}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        column: usize,
        msg: String,
    },
    #[error("{}: format {found}, this build reads {FORMAT}", path.display())]
    Format { path: PathBuf, found: u32 },
    #[error("{}: made for other driveline or solver settings ({found}, these are {want})", path.display())]
    Settings {
        path: PathBuf,
        found: String,
        want: String,
    },
}

/// A digest of everything a configuration's matrices depend on (the
/// driveline's and the solver's parameters, and this build's version): a
/// list made with other settings is not used.
#[must_use]
pub fn settings_id(driveline: &DrivelineParams, solver: &SolverParams) -> String {
    static CRC64: crc::Crc<u64> = crc::Crc::<u64>::new(&crc::CRC_64_XZ);
    let text = format!("{} {driveline:?} {solver:?}", env!("CARGO_PKG_VERSION"));
    format!("{:016x}", CRC64.checksum(text.as_bytes()))
}

impl KeptConfigs {
    #[must_use]
    pub fn new(settings: String, keys: Vec<u64>) -> Self {
        Self {
            format: FORMAT,
            settings,
            keys,
        }
    }

    /// Reads a list from `text` (of `path`, for the errors), checked against
    /// the settings id `want`.
    pub fn parse(path: &Path, text: &str, want: &str) -> Result<Self, KeepError> {
        let k: Self = serde_json::from_str(text).map_err(|e| KeepError::Parse {
            path: path.to_path_buf(),
            line: e.line(),
            column: e.column(),
            msg: e.to_string(),
        })?;
        if k.format != FORMAT {
            return Err(KeepError::Format {
                path: path.to_path_buf(),
                found: k.format,
            });
        }
        if k.settings != want {
            return Err(KeepError::Settings {
                path: path.to_path_buf(),
                found: k.settings,
                want: want.to_string(),
            });
        }
        Ok(k)
    }

    /// The list as a file's text (one line).
    #[must_use]
    pub fn to_json(&self) -> String {
        // A struct of a number, a string and numbers always serializes.
        serde_json::to_string(self).unwrap_or_default() + "\n"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_list_round_trips_and_is_refused_for_other_settings() {
        let dl = DrivelineParams::default();
        let sp = SolverParams::default();
        let id = settings_id(&dl, &sp);
        assert_eq!(id.len(), 16);
        let k = KeptConfigs::new(id.clone(), vec![1, 1 << 32 | 5, 7]);
        let p = Path::new("plant.json");
        assert_eq!(KeptConfigs::parse(p, &k.to_json(), &id).expect("reads"), k);
        let other = SolverParams {
            event_step_rad: 2.0,
            ..SolverParams::default()
        };
        let id2 = settings_id(&dl, &other);
        assert_ne!(id, id2);
        let e = KeptConfigs::parse(p, &k.to_json(), &id2).expect_err("other settings");
        assert!(e.to_string().contains("made for other"), "{e}");
        let e = KeptConfigs::parse(p, "{\"format\": 1,\n \"settings\": 3}", &id)
            .expect_err("malformed");
        assert!(e.to_string().starts_with("plant.json:2:"), "{e}");
        let text = k.to_json().replace("\"format\":1", "\"format\":9");
        let e = KeptConfigs::parse(p, &text, &id).expect_err("format");
        assert!(e.to_string().contains("format 9"), "{e}");
    }
}
