//! Why a bench peer could not start.

use crate::can::MappingError;
use crate::can::protection::ProtectionError;
use crate::dbc::LoadError;
use crate::peers::cycle::CycleError;
use crate::peers::engine::EngineError;

#[derive(Debug, thiserror::Error)]
pub enum PeerError {
    #[error(transparent)]
    Dbc(#[from] LoadError),
    #[error(transparent)]
    Mapping(#[from] MappingError),
    #[error(transparent)]
    Protection(#[from] ProtectionError),
    #[error(transparent)]
    Engine(#[from] EngineError),
    #[error(transparent)]
    Cycle(#[from] CycleError),
    #[error("signal table: {key} is removed, but this peer needs it")]
    Unmapped { key: &'static str },
    #[error("message {message} has no GenMsgCycleTime: this peer sends it cyclically")]
    NoCycle { message: String },
}
