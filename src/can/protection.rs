//! Where a protected message carries its Counter and CRC, found once per
//! message from the DBC: a message with an `E2EDataID` attribute has a CRC
//! signal (an unsigned, byte-aligned byte) and, optionally, a counter
//! signal, named by the node settings. The rule itself is `crate::e2e`'s.
//! Pure.

use crate::dbc::{Database, SignalKind};
use crate::e2e;

/// Counter/CRC layout of one message.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct Protection {
    pub data_id: u16,
    /// Index of the CRC signal in the message.
    pub crc_signal: usize,
    /// Payload byte of the CRC.
    pub crc_byte: usize,
    /// Index of the counter signal, if the message has one.
    pub counter_signal: Option<usize>,
}

/// A protected message whose layout does not fit the rule.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProtectionError {
    #[error("message {message}: E2EDataID {value} does not fit 16 bits")]
    DataId { message: String, value: String },
    #[error("message {message} has an E2EDataID but no CRC signal {signal}")]
    NoCrc { message: String, signal: String },
    #[error("message {message}: CRC signal {signal} must be an unsigned byte-aligned 8-bit signal")]
    CrcShape { message: String, signal: String },
}

impl Protection {
    /// The layout of message `idx`, or `None` where it has no `E2EDataID`.
    pub fn of(
        db: &Database,
        idx: usize,
        counter_signal: &str,
        crc_signal: &str,
    ) -> Result<Option<Self>, ProtectionError> {
        let m = &db.messages[idx];
        let Some(id) = m.attribute("E2EDataID").filter(|v| *v > 0.0) else {
            return Ok(None);
        };
        let data_id = u16::try_from(id as i64).map_err(|_| ProtectionError::DataId {
            message: m.name.clone(),
            value: id.to_string(),
        })?;
        let crc = m
            .signal_index(crc_signal)
            .ok_or_else(|| ProtectionError::NoCrc {
                message: m.name.clone(),
                signal: crc_signal.to_string(),
            })?;
        let cs = &m.signals[crc];
        if cs.size != 8
            || !cs.start_bit.is_multiple_of(8)
            || cs.kind != (SignalKind::Integer { signed: false })
        {
            return Err(ProtectionError::CrcShape {
                message: m.name.clone(),
                signal: cs.name.clone(),
            });
        }
        Ok(Some(Self {
            data_id,
            crc_signal: crc,
            crc_byte: usize::from(cs.start_bit / 8),
            counter_signal: m.signal_index(counter_signal),
        }))
    }

    /// The CRC of `payload` (its own byte not covered).
    #[must_use]
    pub fn crc(&self, payload: &[u8]) -> u8 {
        e2e::crc8(self.data_id, payload, self.crc_byte)
    }

    /// Writes the CRC into `payload`.
    pub fn seal(&self, payload: &mut [u8]) {
        payload[self.crc_byte] = self.crc(payload);
    }
}
