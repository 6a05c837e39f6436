//! The TCU (and its bench peers) as CAN nodes: the one table between logical
//! signals and `MESSAGE.SIGNAL` names ([`mapping`]), the Counter/CRC layout
//! of a protected message ([`protection`]), the TCU's node ([`node`]: frames
//! in, checked and decoded; the core stepped; frames out on their cycle),
//! J1939's PGN matching and address claim ([`j1939`]), and the [`Peer`]
//! interface the daemon drives. Pure: handed the time and
//! the frames.

pub mod inject;
pub mod j1939;
pub mod mapping;
pub mod node;
pub mod peer;
pub mod protection;
pub mod xcp;

pub use mapping::{Bench, Mapping, MappingError, Scope, SignalRef};
pub use node::{Node, NodeError, NodeSettings};
pub use peer::{Level, Note, Peer};
