//! Skins: the TCU's logical signals bound to a production contract, in one
//! TOML file. Reading a skin reads files (the skin and its DBCs) and
//! nothing else; everything after that is pure.
//!
//! ```toml
//! dbc = "vw_mqb.dbc"        # beside the skin, else in a directory of TCU_DBC_PATH
//! bench_dbc = "../dbc/tcu.dbc"                 # optional: bench-only messages ...
//! bench_messages = ["PLANT_Engine", "DRV_Controls"]   # ... taken from it
//! tx_nodes = ["Getriebe_DQ_Hybrid_MQB", "PLANT"]      # DBC nodes the TCU sends for
//!
//! [cycle_ms]                # GenMsgCycleTime per message, ms (sets the roles:
//! Getriebe_11 = 10          # a tx_nodes message with a cycle is sent)
//!
//! [e2e.Getriebe_11]         # per-message protection, over the DBC's attributes
//! profile = "VW_MQB"        # a name of e2e::catalogue
//! data_id_list = [0x3F, 0x69, ...]   # 16 bytes (list profiles), or data_id = 0x10F0
//! checksum = "CHECKSUM"
//! counter = "COUNTER"       # optional
//!
//! [signals]                 # logical name = "MESSAGE.SIGNAL", as in the config
//! engine_speed_rpm = "PLANT_Engine.EngineSpeed"
//! ```
//!
//! ```toml
//! [convert]                 # bus physical value -> the TCU's units, by logical name:
//! engine_torque_actual_nm = { scale = 3.0 }              # logical = phys * scale + offset
//! torque_request_mode = { table = [[0, 0], [1, 3], [2, 1]] }   # [logical, bus] codes
//!
//! [j1939]                   # a J1939 contract: PGN matching and address claim
//! source_address = 3
//! name = 0x8000_0300_0000_0001
//! ```
//!
//! A name the DBC lacks, an unknown profile or a bad list is an error with
//! the skin's path, the line and the name.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use toml::Spanned;

use crate::can::j1939::J1939Settings;
use crate::can::mapping::{Conversion, MAX_TABLE};
use crate::can::protection::{MessageE2e, profile_named};
use crate::dbc::{Database, LoadError};
use crate::e2e::{DataId, DataIdKind};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSkin {
    dbc: Spanned<PathBuf>,
    bench_dbc: Option<Spanned<PathBuf>>,
    #[serde(default)]
    bench_messages: Vec<Spanned<String>>,
    tx_nodes: Option<Vec<String>>,
    #[serde(default)]
    cycle_ms: BTreeMap<String, Spanned<u32>>,
    #[serde(default)]
    e2e: BTreeMap<String, Spanned<RawE2e>>,
    #[serde(default)]
    signals: BTreeMap<String, Spanned<String>>,
    #[serde(default)]
    convert: BTreeMap<String, Spanned<RawConv>>,
    j1939: Option<J1939Settings>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConv {
    scale: Option<f64>,
    offset: Option<f64>,
    #[serde(default)]
    table: Vec<(f64, f64)>,
    /// A percent of the engine reference torque (`[j1939]
    /// reference_torque_nm` until the engine's EC1 tells it).
    #[serde(default)]
    percent_of_reference: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawE2e {
    profile: String,
    data_id: Option<u16>,
    data_id_list: Option<Vec<u8>>,
    checksum: String,
    counter: Option<String>,
}

/// A signal table: logical name -> `MESSAGE.SIGNAL`.
pub type SignalTable = BTreeMap<String, String>;

/// A skin, read and checked against its DBC.
#[derive(Debug)]
pub struct Skin {
    pub path: PathBuf,
    /// The production DBC with the bench messages added and the skin's
    /// cycle times set.
    pub db: Database,
    /// DBC nodes whose cyclic messages the TCU sends.
    pub tx_nodes: Option<Vec<String>>,
    /// Protection per message name.
    pub e2e: BTreeMap<String, MessageE2e>,
    /// The signal table.
    pub signals: SignalTable,
    /// Unit and code conversions by logical name.
    pub conversions: BTreeMap<String, Conversion>,
    /// J1939 network management, for a J1939 contract.
    pub j1939: Option<J1939Settings>,
}

/// A skin that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum SkinError {
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}:{line}: {message}", path.display())]
    Invalid {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error(transparent)]
    Dbc(#[from] LoadError),
}

/// Where a DBC named by a skin is: beside the skin, else in the first
/// directory of `search` (the `TCU_DBC_PATH` entries) that has it.
#[must_use]
pub fn find_dbc(skin_dir: &Path, name: &Path, search: &[PathBuf]) -> Option<PathBuf> {
    if name.is_absolute() {
        return name.is_file().then(|| name.to_path_buf());
    }
    std::iter::once(skin_dir.to_path_buf())
        .chain(search.iter().cloned())
        .map(|d| d.join(name))
        .find(|p| p.is_file())
}

/// The directories of `TCU_DBC_PATH` (colon-separated).
#[must_use]
pub fn search_path() -> Vec<PathBuf> {
    std::env::var_os("TCU_DBC_PATH")
        .map(|v| std::env::split_paths(&v).collect())
        .unwrap_or_default()
}

/// The skin's text, for errors that name a line.
struct Ctx<'a> {
    path: &'a Path,
    text: &'a str,
}

impl Ctx<'_> {
    fn invalid(&self, offset: usize, message: String) -> SkinError {
        SkinError::Invalid {
            path: self.path.to_path_buf(),
            line: self.text[..offset.min(self.text.len())]
                .matches('\n')
                .count()
                + 1,
            message,
        }
    }

    fn locate(
        &self,
        name: &Spanned<PathBuf>,
        key: &str,
        search: &[PathBuf],
    ) -> Result<PathBuf, SkinError> {
        let dir = self.path.parent().unwrap_or(Path::new("."));
        find_dbc(dir, name.get_ref(), search).ok_or_else(|| {
            self.invalid(
                name.span().start,
                format!(
                    "{key} = \"{}\": no such file beside the skin or in TCU_DBC_PATH ({})",
                    name.get_ref().display(),
                    search
                        .iter()
                        .map(|p| p.display().to_string())
                        .collect::<Vec<_>>()
                        .join(":")
                ),
            )
        })
    }

    /// The production DBC with the bench messages added.
    fn contract(&self, raw: &RawSkin, search: &[PathBuf]) -> Result<Database, SkinError> {
        // Production DBCs carry doubtful but decodable details (overlapping
        // signals in messages a TCU never touches): loaded leniently.
        let mut db = Database::load(&self.locate(&raw.dbc, "dbc", search)?)?;
        let Some(b) = &raw.bench_dbc else {
            if let Some(n) = raw.bench_messages.first() {
                return Err(self.invalid(n.span().start, "bench_messages without bench_dbc".into()));
            }
            return Ok(db);
        };
        let bench = Database::load_strict(&self.locate(b, "bench_dbc", search)?)?;
        for name in &raw.bench_messages {
            let m = bench
                .message_by_name(name.get_ref())
                .ok_or_else(|| {
                    self.invalid(
                        name.span().start,
                        format!(
                            "bench_messages: {} has no message {}",
                            bench.path.display(),
                            name.get_ref()
                        ),
                    )
                })?
                .clone();
            db.add_message(m).map_err(|m| {
                self.invalid(
                    name.span().start,
                    format!(
                        "bench_messages: {} (ID {}) collides with a message of {}",
                        m.name,
                        m.id,
                        db.path.display()
                    ),
                )
            })?;
        }
        Ok(db)
    }

    fn cycles(&self, raw: &RawSkin, db: &mut Database) -> Result<(), SkinError> {
        for (name, ms) in &raw.cycle_ms {
            let Some(m) = db.messages.iter_mut().find(|m| &m.name == name) else {
                return Err(self.invalid(
                    ms.span().start,
                    format!("cycle_ms: the DBC has no message {name}"),
                ));
            };
            if *ms.get_ref() == 0 {
                return Err(self.invalid(ms.span().start, format!("cycle_ms.{name}: must be > 0")));
            }
            m.cycle_time_ms = Some(*ms.get_ref());
        }
        Ok(())
    }

    fn e2e(
        &self,
        name: &str,
        spanned: &Spanned<RawE2e>,
        db: &Database,
    ) -> Result<MessageE2e, SkinError> {
        let at = spanned.span().start;
        let x = spanned.get_ref();
        let Some(m) = db.message_by_name(name) else {
            return Err(self.invalid(at, format!("e2e: the DBC has no message {name}")));
        };
        for s in std::iter::once(&x.checksum).chain(x.counter.as_ref()) {
            if m.signal_index(s).is_none() {
                return Err(
                    self.invalid(at, format!("e2e.{name}: message {name} has no signal {s}"))
                );
            }
        }
        let profile =
            profile_named(name, &x.profile).map_err(|e| self.invalid(at, format!("e2e.{e}")))?;
        let data_id = match (profile.data_id, x.data_id, &x.data_id_list) {
            (DataIdKind::None, None, None) => DataId::None,
            (DataIdKind::Fixed, Some(d), None) => DataId::Fixed(d),
            (DataIdKind::List, None, Some(l)) => {
                DataId::List(<[u8; 16]>::try_from(l.as_slice()).map_err(|_| {
                    self.invalid(
                        at,
                        format!(
                            "e2e.{name}: data_id_list has {} bytes, profile {} needs 16",
                            l.len(),
                            profile.name
                        ),
                    )
                })?)
            }
            (kind, ..) => {
                let want = match kind {
                    DataIdKind::None => "neither data_id nor data_id_list",
                    DataIdKind::Fixed => "data_id (and no data_id_list)",
                    DataIdKind::List => "data_id_list (and no data_id)",
                };
                return Err(self.invalid(
                    at,
                    format!("e2e.{name}: profile {} takes {want}", profile.name),
                ));
            }
        };
        Ok(MessageE2e {
            profile,
            data_id,
            checksum_signal: x.checksum.clone(),
            counter_signal: x.counter.clone(),
        })
    }

    fn signals(&self, raw: &RawSkin, db: &Database) -> Result<SignalTable, SkinError> {
        let mut signals = BTreeMap::new();
        for (key, value) in &raw.signals {
            let v = value.get_ref();
            if let Some((m, s)) = v.split_once('.') {
                let found = db.message_by_name(m).map(|m| m.signal_index(s).is_some());
                if found != Some(true) {
                    let why = if found.is_none() {
                        format!("the DBC has no message {m}")
                    } else {
                        format!("message {m} has no signal {s}")
                    };
                    return Err(
                        self.invalid(value.span().start, format!("signals.{key} = {v:?}: {why}"))
                    );
                }
            }
            signals.insert(key.clone(), v.clone());
        }
        Ok(signals)
    }
}

impl Skin {
    /// Reads the skin at `path`, its DBC and bench DBC, and checks every
    /// name it uses.
    pub fn load(path: &Path, search: &[PathBuf]) -> Result<Self, SkinError> {
        let text = std::fs::read_to_string(path).map_err(|source| SkinError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_text(path, &text, search)
    }

    /// The skin `text` (read from `path`: errors name it, its DBC is found
    /// beside it or in `search`).
    pub fn from_text(path: &Path, text: &str, search: &[PathBuf]) -> Result<Self, SkinError> {
        let cx = Ctx { path, text };
        let raw: RawSkin = toml::from_str(text)
            .map_err(|e| cx.invalid(e.span().map_or(0, |s| s.start), e.message().to_string()))?;
        let mut db = cx.contract(&raw, search)?;
        cx.cycles(&raw, &mut db)?;
        let mut e2e = BTreeMap::new();
        for (name, x) in &raw.e2e {
            e2e.insert(name.clone(), cx.e2e(name, x, &db)?);
        }
        let signals = cx.signals(&raw, &db)?;
        let mut conversions = BTreeMap::new();
        for (key, c) in &raw.convert {
            let x = c.get_ref();
            let mut conv =
                Conversion::new(x.scale.unwrap_or(1.0), x.offset.unwrap_or(0.0), &x.table)
                    .ok_or_else(|| {
                        cx.invalid(
                            c.span().start,
                            format!(
                        "convert.{key}: scale must be finite and not 0, at most {MAX_TABLE} codes"
                    ),
                        )
                    })?;
            if x.percent_of_reference {
                let reference = raw
                    .j1939
                    .and_then(|j| j.reference_torque_nm)
                    .filter(|r| r.is_finite() && *r > 0.0)
                    .ok_or_else(|| {
                        cx.invalid(
                            c.span().start,
                            format!(
                                "convert.{key}: percent_of_reference needs [j1939] reference_torque_nm > 0 (N m, assumed until EC1 arrives)"
                            ),
                        )
                    })?;
                conv = conv.of_reference(reference);
            }
            if !signals.contains_key(key) {
                return Err(cx.invalid(
                    c.span().start,
                    format!("convert.{key}: not a signal of the skin's [signals] table"),
                ));
            }
            conversions.insert(key.clone(), conv);
        }
        Ok(Self {
            path: path.to_path_buf(),
            db,
            tx_nodes: raw.tx_nodes,
            e2e,
            signals,
            conversions,
            j1939: raw.j1939,
        })
    }
}
