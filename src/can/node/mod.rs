//! The TCU as a CAN node, pure: frames and the time go in, frames and events
//! come out. It decodes received frames into the core's inputs (checking
//! length, Counter and CRC), steps the core, and encodes the outputs of every
//! transmitted message when its cycle is due. The daemon feeds it the clock
//! and the socket; tests feed it numbers.
//!
//! A file per job: the node, its settings and the control step here;
//! [`receive`] (decode, E2E, supervision, J1939 in front), `transmit`
//! (cycles, encode, fault injection), [`diagnostics`] (what UDS reads and
//! changes, the DTC memory), `j1939_diag` (DM1/DM2), `summary` (the counts
//! at shutdown) and `peer` (the daemon's [`Peer`] interface).

mod dashboard;
pub mod diagnostics;
mod j1939_diag;
mod peer;
mod receive;
mod summary;
mod transmit;
mod xcp;

use std::collections::HashMap;
use std::sync::Arc;

use crate::bus::Frame;
use crate::can::inject::TxFaults;
use crate::can::j1939::transport::Transport;
use crate::can::j1939::{self, AddressClaim, J1939Settings, Requester};
use crate::can::mapping::{Conversion, Mapping};
use crate::can::peer::Note;
use crate::can::protection::{E2eSettings, Protection, ProtectionError};
pub use crate::can::xcp::XcpSettings;
use crate::dbc::{Database, DecodeBuf, FrameId};
use crate::diag::{Dtc, DtcMemory, DtcParams, Server, SupervisionParams, Supervisor, UdsParams};
use crate::e2e::{CounterCheck, Mismatch, SmConfig, StateMachine, Status};
use crate::solver::ExactStats;
use crate::tcu::TcuError;
use crate::tcu::core::{CoreParams, Event, Input, InputSet, Output, Tcu};
use crate::timing::TimingFigures;

/// Node settings (validated by `config`).
#[derive(Clone, Debug, PartialEq)]
pub struct NodeSettings {
    /// DBC nodes whose messages this process transmits. Default `["TCU", "PLANT"]`.
    pub tx_nodes: Vec<String>,
    /// Which messages are protected, by which profile, and the receiver's
    /// counter check.
    pub e2e: E2eSettings,
    /// The E2E state machine's window, per received message.
    pub e2e_window: SmConfig,
    /// A received message is missing after this many of its cycle times. Default 5.
    pub timeout_cycles: f64,
    /// A J1939 contract: extended IDs matched by PGN, and the address claim.
    /// Default none.
    pub j1939: Option<J1939Settings>,
    /// Receive supervision (debounce) of the received messages.
    pub supervision: SupervisionParams,
    /// The DTC memory's confirmation and aging.
    pub dtc: DtcParams,
    /// The UDS server's timing and security.
    pub uds: UdsParams,
    /// `ReadDataByIdentifier` 0xF190: 17 ASCII characters. Default `TCUEMU00000000001`.
    pub vin: String,
    /// Substitute values (AUTOSAR COM's timeout substitution): while the
    /// message that carries an input has a confirmed receive fault, the
    /// input reads this value instead of the last received one. Default
    /// none (the last value is held; the engine's and driver's reactions
    /// are the fault table's).
    pub substitutes: Vec<(Input, f64)>,
    pub core: CoreParams,
    /// The XCP slave (`[xcp]`); `None`: no XCP.
    pub xcp: Option<XcpSettings>,
}

impl Default for NodeSettings {
    fn default() -> Self {
        Self {
            tx_nodes: vec!["TCU".into(), "PLANT".into()],
            e2e: E2eSettings::default(),
            e2e_window: SmConfig::default(),
            timeout_cycles: 5.0,
            j1939: None,
            supervision: SupervisionParams::default(),
            dtc: DtcParams::default(),
            uds: UdsParams::default(),
            vin: DEFAULT_VIN.into(),
            substitutes: Vec::new(),
            core: CoreParams::default(),
            xcp: None,
        }
    }
}

/// The VIN answered when none is configured.
pub const DEFAULT_VIN: &str = "TCUEMU00000000001";

/// How often the TCU asks for EC1 until the engine answers, s.
const EC1_REQUEST_INTERVAL_S: f64 = 5.0;

/// The dashboard's state in the node (`dashboard.rs`): its signals (the
/// XCP registry's measurements), their sources, the shift recorder.
struct DashNode {
    signals: Arc<Vec<crate::dashboard::Signal>>,
    sources: Vec<crate::can::xcp::Source>,
    shifts: crate::dashboard::ShiftRecorder,
}

/// Per-message counts, reported at shutdown.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct MessageStats {
    pub sent: u64,
    pub received: u64,
    pub dropped_length: u64,
    /// Checksum, Data ID nibble or counter range wrong (E2E `ERROR`).
    pub dropped_crc: u64,
    /// The counter of the previous frame again (`REPEATED`).
    pub dropped_repeated: u64,
    /// A counter step outside `1..=max_delta` (`WRONGSEQUENCE`).
    pub dropped_sequence: u64,
    /// In sequence after a wrong sequence, not yet trusted (`SYNC`).
    pub dropped_sync: u64,
    pub dropped_decode: u64,
    /// Values clamped into range: outputs to the DBC's range on transmit,
    /// inputs that were not finite.
    pub clamped: u64,
    pub encode_errors: u64,
    pub late: u64,
    /// Frames a fault injection stopped, froze, corrupted, delayed or held.
    pub injected: u64,
}

impl MessageStats {
    #[must_use]
    pub fn dropped(&self) -> u64 {
        self.dropped_length
            + self.dropped_crc
            + self.dropped_repeated
            + self.dropped_sequence
            + self.dropped_sync
            + self.dropped_decode
    }
}

struct RxMessage {
    message: usize,
    e2e: Option<Protection>,
    counter: CounterCheck,
    sm: StateMachine,
    inputs: Vec<(usize, Input, Conversion)>,
    last_rx_s: Option<f64>,
    timeout_s: Option<f64>,
    last_log_s: f64,
    stats: MessageStats,
    sup: Supervisor,
    /// The substitute values of its inputs, while a fault is confirmed.
    substitutes: Vec<(Input, f64)>,
}

struct TxMessage {
    message: usize,
    period_s: f64,
    next_due_s: f64,
    counter: u16,
    e2e: Option<Protection>,
    outputs: Vec<(usize, Output, Conversion)>,
    stats: MessageStats,
    faults: TxFaults,
    /// A J1939 Request asked for it: sent with the next frames, out of cycle.
    requested: bool,
}

/// Why a received frame was dropped.
#[derive(Clone, Debug, PartialEq)]
pub enum Drop {
    Length {
        got: usize,
        expected: usize,
    },
    /// The profile's check failed (checksum, Data ID nibble, counter range).
    Checksum(Mismatch),
    /// The counter check refused the frame.
    Counter(Status),
    Decode(String),
}

/// What happened to one received frame.
#[derive(Clone, Debug, PartialEq)]
pub enum RxOutcome {
    /// Not a message this node receives (the socket filter should have kept it out).
    Ignored,
    Accepted,
    /// Dropped; `log` is set at most once a second per message.
    Dropped {
        message: String,
        why: Drop,
        log: bool,
    },
}
/// The node.
pub struct Node {
    db: Arc<Database>,
    rx: Vec<RxMessage>,
    rx_by_id: HashMap<FrameId, usize>,
    tx: Vec<TxMessage>,
    inputs: InputSet,
    core: Tcu,
    e2e: E2eSettings,
    window: SmConfig,
    /// J1939 address claim (a J1939 contract only).
    claim: Option<AddressClaim>,
    /// J1939 transport protocol (reassembly of long groups such as EC1).
    transport: Option<Transport>,
    /// Asks the engine for EC1 until it comes (a J1939 contract that maps
    /// `engine_reference_torque_nm`).
    ec1: Option<Requester>,
    /// J1939-73 diagnostic messages (a J1939 contract only).
    dm: Option<DmState>,
    /// What percent torques are of.
    reference: ReferenceTorque,
    /// Transport answers (CTS, acknowledgements) to send with the next frames.
    pending: Vec<Frame>,
    /// Notes for the daemon's log, taken at the next tick.
    notes: Vec<Note>,
    /// The solver's counters when the scheduler's wake-up began.
    work_mark: ExactStats,
    /// Receive slots of the engine ECU's torque message, the driver
    /// controls and the gear request.
    engine_slot: Option<usize>,
    driver_slot: Option<usize>,
    gear_request_slot: Option<usize>,
    supervision: SupervisionParams,
    dtcs: DtcMemory,
    /// `None` only while a request is being handled.
    uds: Option<Server>,
    vin: String,
    /// `CommunicationControl`: normal messages received and sent.
    comm_rx: bool,
    comm_tx: bool,
    /// The time of the last step, s.
    now_s: f64,
    /// The last self-test's result.
    self_test: Option<u8>,
    /// A self-test running: when it ends, s, and whether a DTC failed so far.
    self_test_run: Option<(f64, bool)>,
    /// UDS responses the server sent unasked (a pending routine's), to send.
    diag_out: Vec<Vec<u8>>,
    /// Frames an injected delay holds back, with their release time, s.
    delayed: Vec<(f64, Frame)>,
    /// Every injection command applied: (time, command), for the summary.
    injections: Vec<(f64, String)>,
    /// The scheduler's timing, as it last told it.
    timing: TimingFigures,
    /// Decoded signals of the last received frame (reused: no allocation).
    decode_buf: DecodeBuf,
    /// The XCP slave.
    xcp: Option<crate::can::xcp::XcpNode>,
    /// The dashboard's recorder ([`Node::attach_dashboard`]).
    dash: Option<Box<DashNode>>,
}

/// J1939 diagnostic counts, for the summary.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct DmStats {
    pub dm1_sent: u64,
    pub dm2_sent: u64,
    /// DM3 and DM11 clears done.
    pub clears: u64,
    /// Requests for parameter groups the TCU sends, answered out of cycle.
    pub groups_requested: u64,
    /// Requests to the TCU refused (negative Acknowledgement).
    pub refused: u64,
}

/// The DM1 schedule.
#[derive(Clone, Debug, Default)]
struct DmState {
    next_dm1_s: f64,
    /// The active DTCs (SPN, FMI) in the last DM1.
    last_active: Vec<(u32, u8)>,
    stats: DmStats,
}

/// The engine reference torque the percent conversions use.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ReferenceTorque {
    /// The skin's assumption, N m.
    pub assumed_nm: Option<f64>,
    /// The conversions' current reference, N m.
    pub current_nm: Option<f64>,
    /// The source address of the EC1 that set it.
    pub from: Option<u8>,
}

/// Error building a node from a database and settings.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Protection(#[from] ProtectionError),
    #[error("message {message} is both transmitted (by {transmitter}) and received by this node")]
    BothWays {
        message: String,
        transmitter: String,
    },
    #[error(transparent)]
    Core(#[from] TcuError),
    #[error(
        "xcp.{role} = 0x{:X} is the ID of the contract's message {message}: give XCP IDs no message uses",
        id.raw | if id.extended { 0x8000_0000 } else { 0 }
    )]
    XcpIdTaken {
        role: &'static str,
        id: FrameId,
        message: String,
    },
    #[error(
        "tx_nodes: {node} is not a node of {dbc} (nodes: {known}), nor any other entry: the TCU would send nothing"
    )]
    UnknownTxNode {
        node: String,
        dbc: String,
        known: String,
    },
}

/// XCP's CAN IDs must be no message's of the contract.
pub(super) fn check_xcp_ids(
    db: &Database,
    (master, slave): (FrameId, FrameId),
) -> Result<(), NodeError> {
    for (role, id) in [("can_id_master", master), ("can_id_slave", slave)] {
        if let Some(m) = db.messages.iter().find(|m| m.id == id) {
            return Err(NodeError::XcpIdTaken {
                role,
                id,
                message: m.name.clone(),
            });
        }
    }
    Ok(())
}

/// `tx_nodes` of which the DBC knows none: the daemon would send nothing
/// (a typo), said so. (One unknown beside known ones is let pass: the
/// default `["TCU", "PLANT"]` meets DBCs without the bench's `PLANT`.)
fn check_tx_nodes(db: &Database, tx_nodes: &[String]) -> Result<(), NodeError> {
    let known: std::collections::BTreeSet<&str> = db
        .nodes
        .iter()
        .map(String::as_str)
        .chain(db.messages.iter().filter_map(|m| m.transmitter.as_deref()))
        .collect();
    if tx_nodes.iter().any(|n| known.contains(n.as_str())) {
        return Ok(());
    }
    match tx_nodes.first() {
        Some(node) => Err(NodeError::UnknownTxNode {
            node: node.clone(),
            dbc: db.path.display().to_string(),
            known: known.into_iter().collect::<Vec<_>>().join(", "),
        }),
        None => Ok(()),
    }
}

fn e2e_layout(
    db: &Database,
    idx: usize,
    s: &NodeSettings,
) -> Result<Option<Protection>, ProtectionError> {
    Protection::of(db, idx, &s.e2e)
}

impl Node {
    /// The received messages (those that carry a mapped input) and their
    /// slots by matching key.
    fn receivers(
        db: &Database,
        mapping: &Mapping,
        settings: &NodeSettings,
        key: &dyn Fn(FrameId) -> FrameId,
    ) -> Result<(Vec<RxMessage>, HashMap<FrameId, usize>), NodeError> {
        let mut rx: Vec<RxMessage> = Vec::new();
        let mut rx_by_id = HashMap::new();
        for (input, r) in &mapping.inputs {
            let slot = if let Some(&i) = rx_by_id.get(&key(db.messages[r.message].id)) {
                i
            } else {
                let m = &db.messages[r.message];
                let timeout_s = m
                    .cycle_time_ms
                    .map(|c| f64::from(c) * 1e-3 * settings.timeout_cycles);
                rx.push(RxMessage {
                    message: r.message,
                    e2e: e2e_layout(db, r.message, settings)?,
                    counter: CounterCheck::default(),
                    sm: StateMachine::default(),
                    inputs: Vec::new(),
                    last_rx_s: None,
                    timeout_s,
                    last_log_s: f64::NEG_INFINITY,
                    stats: MessageStats::default(),
                    sup: Supervisor::new(timeout_s),
                    substitutes: Vec::new(),
                });
                rx_by_id.insert(key(m.id), rx.len() - 1);
                rx.len() - 1
            };
            rx[slot].inputs.push((r.signal, *input, r.conv));
            if let Some(&(_, x)) = settings.substitutes.iter().find(|(i, _)| i == input) {
                rx[slot].substitutes.push((*input, x));
            }
        }
        Ok((rx, rx_by_id))
    }

    /// Builds the node: which messages it receives (those that carry a mapped
    /// input) and transmits (those of `tx_nodes` with a cycle time).
    pub fn new(
        db: Arc<Database>,
        mapping: &Mapping,
        settings: &NodeSettings,
    ) -> Result<Self, NodeError> {
        check_tx_nodes(&db, &settings.tx_nodes)?;
        let key = |id: FrameId| {
            if settings.j1939.is_some() {
                j1939::key(id)
            } else {
                id
            }
        };
        let (mut rx, rx_by_id) = Self::receivers(&db, mapping, settings, &key)?;
        let mut tx = Vec::new();
        for (idx, m) in db.messages.iter().enumerate() {
            let ours = m
                .transmitter
                .as_ref()
                .is_some_and(|t| settings.tx_nodes.contains(t));
            let Some(cycle) = m.cycle_time_ms.filter(|_| ours) else {
                continue;
            };
            if rx_by_id.contains_key(&key(m.id)) {
                return Err(NodeError::BothWays {
                    message: m.name.clone(),
                    transmitter: m.transmitter.clone().unwrap_or_default(),
                });
            }
            tx.push(TxMessage {
                message: idx,
                period_s: f64::from(cycle) * 1e-3,
                next_due_s: 0.0,
                counter: 0,
                e2e: e2e_layout(&db, idx, settings)?,
                outputs: mapping
                    .outputs
                    .iter()
                    .filter(|(_, r)| r.message == idx)
                    .map(|(o, r)| (r.signal, *o, r.conv))
                    .collect(),
                stats: MessageStats::default(),
                faults: TxFaults::default(),
                requested: false,
            });
        }
        for r in &mut rx {
            r.sup.start(0.0, &settings.supervision);
        }
        let mut node = Self {
            db,
            rx_by_id,
            tx,
            inputs: InputSet::default(),
            core: Tcu::new(settings.core.clone())?,
            claim: settings.j1939.map(AddressClaim::new),
            transport: settings.j1939.map(|j| Transport::new(j.source_address)),
            dm: settings.j1939.map(|_| DmState::default()),
            ec1: settings
                .j1939
                .filter(|_| mapping.input(Input::EngineReferenceTorqueNm).is_some())
                .map(|_| Requester::new(j1939::PGN_EC1, EC1_REQUEST_INTERVAL_S)),
            reference: ReferenceTorque {
                assumed_nm: settings.j1939.and_then(|j| j.reference_torque_nm),
                current_nm: settings.j1939.and_then(|j| j.reference_torque_nm),
                from: None,
            },
            pending: Vec::new(),
            notes: Vec::new(),
            work_mark: ExactStats::default(),
            e2e: settings.e2e.clone(),
            window: settings.e2e_window,
            engine_slot: Self::slot_of(&rx, Input::EngineTorqueActualNm),
            driver_slot: Self::slot_of(&rx, Input::SelectorRequest),
            gear_request_slot: Self::slot_of(&rx, Input::RequestedGear),
            rx,
            supervision: settings.supervision,
            dtcs: DtcMemory::new(settings.dtc),
            uds: Some(Server::new(settings.uds)),
            vin: settings.vin.clone(),
            comm_rx: true,
            comm_tx: true,
            now_s: 0.0,
            self_test: None,
            self_test_run: None,
            diag_out: Vec::new(),
            delayed: Vec::new(),
            injections: Vec::new(),
            timing: TimingFigures::default(),
            decode_buf: DecodeBuf::default(),
            xcp: None,
            dash: None,
        };
        if let Some(x) = &settings.xcp {
            node.attach_xcp(x, settings.uds.seed_entropy)?;
        }
        Ok(node)
    }

    /// IDs this node receives: the socket filter list.
    #[must_use]
    pub fn rx_ids(&self) -> Vec<FrameId> {
        let mut ids: Vec<FrameId> = self.rx_by_id.keys().copied().collect();
        if let Some(c) = &self.claim {
            ids.extend(c.rx_ids());
            ids.extend(Transport::rx_ids());
        }
        if let Some((master, _)) = self.xcp.as_ref().and_then(|x| x.can) {
            ids.push(master);
        }
        ids.sort();
        ids
    }

    /// Names and periods of the transmitted messages.
    pub fn tx_messages(&self) -> impl Iterator<Item = (&str, f64)> {
        self.tx
            .iter()
            .map(|t| (self.db.messages[t.message].name.as_str(), t.period_s))
    }

    /// The shortest transmit period, s (the scheduler's tick must divide it).
    #[must_use]
    pub fn min_period_s(&self) -> Option<f64> {
        self.tx.iter().map(|t| t.period_s).reduce(f64::min)
    }

    /// One control step of the core at `now_s`.
    pub fn step(&mut self, now_s: f64) -> Vec<Event> {
        self.now_s = now_s;
        self.supervise(now_s);
        let health = self.health(now_s);
        self.xcp_before_step(now_s);
        let events = self.core.step(now_s, &self.inputs, health);
        let shifted = events
            .iter()
            .any(|e| matches!(e, Event::Strategy(s) if crate::can::xcp::is_shift_event(s)));
        self.xcp_after_step(now_s, shifted);
        self.dash_after_step(now_s, &events);
        if events
            .iter()
            .any(|e| matches!(e, Event::PlantDiverged { .. }))
        {
            let snap = self.snapshot();
            self.dtcs.failed(Dtc::PlantDiverged, snap);
        }
        self.watch_temperatures();
        self.step_self_test(now_s);
        if let Some(mut server) = self.uds.take() {
            if let Some(r) = server.poll(now_s, self) {
                self.diag_out.push(r);
            }
            self.take_uds_events(&mut server);
            self.uds = Some(server);
        }
        events
    }

    /// The latest value of a logical input, in the TCU's units.
    #[must_use]
    pub fn input(&self, input: Input) -> Option<f64> {
        self.inputs.get(input)
    }

    #[must_use]
    pub fn core(&self) -> &Tcu {
        &self.core
    }
}
