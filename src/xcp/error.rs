//! The protocol's error codes.

/// The standard's error codes (the second byte of an error packet).
#[derive(Copy, Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[repr(u8)]
pub enum ErrorCode {
    #[error("ERR_CMD_SYNCH")]
    CmdSynch = 0x00,
    #[error("ERR_DAQ_ACTIVE")]
    DaqActive = 0x11,
    #[error("ERR_CMD_UNKNOWN")]
    CmdUnknown = 0x20,
    #[error("ERR_CMD_SYNTAX")]
    CmdSyntax = 0x21,
    #[error("ERR_OUT_OF_RANGE")]
    OutOfRange = 0x22,
    #[error("ERR_WRITE_PROTECTED")]
    WriteProtected = 0x23,
    #[error("ERR_ACCESS_DENIED")]
    AccessDenied = 0x24,
    #[error("ERR_ACCESS_LOCKED")]
    AccessLocked = 0x25,
    #[error("ERR_PAGE_NOT_VALID")]
    PageNotValid = 0x26,
    #[error("ERR_MODE_NOT_VALID")]
    ModeNotValid = 0x27,
    #[error("ERR_SEGMENT_NOT_VALID")]
    SegmentNotValid = 0x28,
    #[error("ERR_SEQUENCE")]
    Sequence = 0x29,
    #[error("ERR_DAQ_CONFIG")]
    DaqConfig = 0x2A,
    #[error("ERR_MEMORY_OVERFLOW")]
    MemoryOverflow = 0x30,
}
