//! Which E2E profile protects a message, and where its checksum and counter
//! sit, found once per message from the DBC. A message is protected when it
//! has an `E2EDataID` attribute or an `E2EProfile` attribute; the profile is
//! `E2EProfile` (a name from [`crate::e2e::catalogue`]) or, without one, the
//! settings' default (`P11`). The checksum and counter are the signals the
//! settings name. The rule itself is `crate::e2e`'s. Pure.

use crate::dbc::bits::bit_positions;
use crate::dbc::{Database, FrameId, Signal, SignalKind};
use crate::e2e::{
    self, CanId, CounterRule, DataId, DataIdKind, E2eError, Field, Mismatch, Protected, catalogue,
};

/// How protected messages are found and checked (the `[node]` settings).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct E2eSettings {
    /// Name of the counter signal. Default `"Counter"`.
    pub counter_signal: String,
    /// Name of the checksum signal. Default `"CRC"`.
    pub crc_signal: String,
    /// Profile of a message with an `E2EDataID` and no `E2EProfile`. Default `"P11"`.
    pub profile: String,
    /// The receiver's counter check. Default: step up to 3, 2 frames to resynchronise.
    pub rule: CounterRule,
    /// Per-message protection that a skin declares, by message name; it
    /// takes precedence over the DBC's attributes. Default none.
    pub messages: std::collections::BTreeMap<String, MessageE2e>,
}

/// One message's protection as a skin declares it.
#[derive(Clone, Debug)]
pub struct MessageE2e {
    pub profile: &'static e2e::Profile,
    pub data_id: DataId,
    /// The checksum signal.
    pub checksum_signal: String,
    /// The counter signal, if any.
    pub counter_signal: Option<String>,
}

impl PartialEq for MessageE2e {
    fn eq(&self, o: &Self) -> bool {
        self.profile.name == o.profile.name
            && self.data_id == o.data_id
            && self.checksum_signal == o.checksum_signal
            && self.counter_signal == o.counter_signal
    }
}

impl Eq for MessageE2e {}

impl Default for E2eSettings {
    fn default() -> Self {
        Self {
            counter_signal: "Counter".into(),
            crc_signal: "CRC".into(),
            profile: "P11".into(),
            rule: CounterRule::default(),
            messages: std::collections::BTreeMap::new(),
        }
    }
}

/// A protected message: the bound profile and the signals it owns.
#[derive(Copy, Clone, Debug)]
pub struct Protection {
    pub guard: Protected,
    pub id: CanId,
    /// Index of the checksum signal in the message.
    pub crc_signal: usize,
    /// Index of the counter signal, if the message has one.
    pub counter_signal: Option<usize>,
}

/// A protected message whose layout does not fit its profile.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProtectionError {
    #[error("message {message}: E2EDataID {value} does not fit 16 bits")]
    DataId { message: String, value: String },
    #[error("message {message} is protected but has no checksum signal {signal}")]
    NoCrc { message: String, signal: String },
    #[error(
        "message {message}: signal {signal} must be an unsigned field of consecutive bits to carry a checksum or counter"
    )]
    FieldShape { message: String, signal: String },
    #[error("message {message}: unknown E2E profile {name:?} (known: {known})")]
    UnknownProfile {
        message: String,
        name: String,
        known: String,
    },
    #[error(
        "message {message}: profile {profile} needs a Data ID list, which only a skin can give"
    )]
    NeedsList {
        message: String,
        profile: &'static str,
    },
    #[error("message {message}: {source}")]
    Bind {
        message: String,
        #[source]
        source: E2eError,
    },
}

/// The frame ID as the checksum sees it.
#[must_use]
pub fn can_id(id: FrameId) -> CanId {
    CanId {
        raw: id.raw,
        extended: id.extended,
    }
}

/// The payload field a signal occupies, if its bits are consecutive in
/// Intel numbering (any Intel signal; a Motorola one within one byte).
#[must_use]
pub fn field_of(s: &Signal) -> Option<Field> {
    if s.kind != (SignalKind::Integer { signed: false }) || s.size == 0 || s.size > 32 {
        return None;
    }
    let bits = bit_positions(s.byte_order, s.start_bit, s.size);
    let lsb = *bits.last()?;
    let consecutive = bits
        .iter()
        .rev()
        .enumerate()
        .all(|(k, b)| usize::from(*b) == usize::from(lsb) + k);
    consecutive.then(|| Field::new(lsb, s.size as u8))
}

/// The shipped profile called `name`, or an error listing the known ones.
pub fn profile_named(message: &str, name: &str) -> Result<&'static e2e::Profile, ProtectionError> {
    catalogue::named(name).ok_or_else(|| ProtectionError::UnknownProfile {
        message: message.to_string(),
        name: name.to_string(),
        known: catalogue::names().join(", "),
    })
}

impl Protection {
    /// The protection of message `idx`, or `None` where it has none.
    pub fn of(db: &Database, idx: usize, s: &E2eSettings) -> Result<Option<Self>, ProtectionError> {
        let m = &db.messages[idx];
        if let Some(x) = s.messages.get(&m.name) {
            let names = E2eSettings {
                counter_signal: x.counter_signal.clone().unwrap_or_default(),
                crc_signal: x.checksum_signal.clone(),
                ..E2eSettings::default()
            };
            return Self::bind(db, idx, x.profile, x.data_id, &names).map(Some);
        }
        let data_id = m.attribute("E2EDataID").filter(|v| *v > 0.0);
        let named = m.text_attribute("E2EProfile");
        if data_id.is_none() && named.is_none() {
            return Ok(None);
        }
        let profile = profile_named(&m.name, named.unwrap_or(&s.profile))?;
        let data_id = match profile.data_id {
            DataIdKind::None => DataId::None,
            DataIdKind::List => {
                return Err(ProtectionError::NeedsList {
                    message: m.name.clone(),
                    profile: profile.name,
                });
            }
            DataIdKind::Fixed => {
                let v = data_id.unwrap_or(0.0);
                DataId::Fixed(
                    u16::try_from(v as i64).map_err(|_| ProtectionError::DataId {
                        message: m.name.clone(),
                        value: v.to_string(),
                    })?,
                )
            }
        };
        Self::bind(db, idx, profile, data_id, s).map(Some)
    }

    /// Binds `profile` with `data_id` to message `idx`, on the signals `s` names.
    pub fn bind(
        db: &Database,
        idx: usize,
        profile: &'static e2e::Profile,
        data_id: DataId,
        s: &E2eSettings,
    ) -> Result<Self, ProtectionError> {
        let m = &db.messages[idx];
        let crc = m
            .signal_index(&s.crc_signal)
            .ok_or_else(|| ProtectionError::NoCrc {
                message: m.name.clone(),
                signal: s.crc_signal.clone(),
            })?;
        let field = |i: usize| {
            field_of(&m.signals[i]).ok_or_else(|| ProtectionError::FieldShape {
                message: m.name.clone(),
                signal: m.signals[i].name.clone(),
            })
        };
        let counter = m.signal_index(&s.counter_signal);
        let guard = Protected::new(
            profile,
            data_id,
            field(crc)?,
            counter.map(field).transpose()?,
            m.size,
        )
        .map_err(|source| ProtectionError::Bind {
            message: m.name.clone(),
            source,
        })?;
        Ok(Self {
            guard,
            id: can_id(m.id),
            crc_signal: crc,
            counter_signal: counter,
        })
    }

    /// Writes `counter`, and then the checksum, into `payload`.
    pub fn seal(&self, payload: &mut [u8], counter: u16) {
        self.guard.seal(self.id, payload, counter);
    }

    /// Checks a received payload; returns its counter.
    pub fn verify(&self, payload: &[u8]) -> Result<u16, Mismatch> {
        self.guard.verify(self.id, payload)
    }

    /// The counter after `c`.
    #[must_use]
    pub fn next_counter(&self, c: u16) -> u16 {
        self.guard.next_counter(c)
    }

    /// The counter's range, `0..modulo` (0 without a counter).
    #[must_use]
    pub fn counter_modulo(&self) -> u16 {
        self.guard.counter_modulo()
    }
}
