//! The TCU's XCP slave as the node holds it: the settings, what each
//! registry entry reads or writes, the slave's session and packets, the
//! calibration log, the A2L. The node's side (its registry, the values
//! filled each step, the calibration taken whole at the next step) is
//! `can::node::xcp`. Pure: the daemon carries the packets.

use crate::bus::Frame;
use crate::dbc::FrameId;
use crate::model::thermal::ThermalParams;
use crate::tcu::core::{Input, Output};
use crate::tcu::strategy::{StrategyEvent, StrategyParams};
use crate::xcp::a2l::{self, Description};
use crate::xcp::registry::Registry;
use crate::xcp::slave::{EventChannel, RES_CAL_PAG, RES_DAQ, RES_STIM, Slave, SlaveParams};
use crate::xcp::space::Space;

/// `[xcp]`: where the slave listens.
#[derive(Clone, Debug, PartialEq)]
pub struct XcpSettings {
    /// XCP on Ethernet (UDP); `None`: off. Default 127.0.0.1:5555.
    pub udp: Option<std::net::SocketAddr>,
    /// XCP on Ethernet (TCP); `None`: off. Default 127.0.0.1:5555.
    pub tcp: Option<std::net::SocketAddr>,
    /// XCP on CAN: the master's command ID (CMD/STIM, from the master) and
    /// the slave's (RES/ERR/EV/SERV/DAQ, from the TCU); `None`: off.
    /// Default 0x7F0 / 0x7F1.
    pub can: Option<(FrameId, FrameId)>,
    /// The CAN IDs were named in the configuration: a clash with the DBC
    /// is an error. The defaults, clashing, turn XCP on CAN off (warned).
    pub can_configured: bool,
    /// The scheduler's wake-up period, s, for the "wake" event's cycle
    /// (set by the daemon; 0: sporadic).
    pub wake_period_s: f64,
    /// The control period, s (the "step" event).
    pub control_period_s: f64,
}

impl Default for XcpSettings {
    fn default() -> Self {
        Self {
            udp: Some(std::net::SocketAddr::from(([127, 0, 0, 1], 5555))),
            tcp: Some(std::net::SocketAddr::from(([127, 0, 0, 1], 5555))),
            can: Some((FrameId::standard(0x7F0), FrameId::standard(0x7F1))),
            can_configured: false,
            wake_period_s: 0.0,
            control_period_s: 0.001,
        }
    }
}

/// Packet limits, bytes: classic CAN's 8 (CAN FD is not served yet);
/// on UDP a CTO of 255 (the A2L's upload by `GET_ID` takes 254 bytes a
/// round trip) and DTOs that hold 50 signals in one ODT.
pub const CAN_MAX_CTO: u8 = 8;
pub const UDP_MAX_CTO: u8 = 255;
pub const UDP_MAX_DTO: u16 = 1024;

/// The event channels, by number.
pub const EVENT_STEP: usize = 0;
pub const EVENT_10MS: usize = 1;
pub const EVENT_WAKE: usize = 2;
pub const EVENT_SHIFT: usize = 3;

/// Which transport a session is on.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Via {
    Can,
    Udp,
}

/// Where a measurement's value comes from.
#[derive(Copy, Clone, Debug)]
pub(crate) enum Source {
    Output(Output),
    Input(Input),
    EngineRadS,
    PrimaryRadS,
    SecondaryRadS,
    /// `w_s` times the engaged gear's ratio.
    SecondaryGearedRadS,
    WheelRadS,
    DamperNm,
    ClutchEngagement,
    Slip(usize),
    SyncTorque(usize),
    Backlash(usize),
    ClutchEnergyJ,
    WOby,
    ClutchCommand,
    LawRc,
    LawFeedback,
    LawFeedforward,
    LawCrNm,
    E2eState(usize),
    Received(usize),
    Dropped(usize),
    TxSent(usize),
    TxLate(usize),
    Ticks,
    Overruns,
    WorstMarginUs,
    SimTrailMs,
    XcpErrors,
    DaqPackets,
    CalChanges,
}

/// What a calibration entry sets.
#[derive(Copy, Clone, Debug)]
pub(crate) enum Target {
    Upshift,
    Downshift,
    PhaseTimeout,
    Strategy(fn(&mut StrategyParams) -> &mut f64),
    Thermal(fn(&mut ThermalParams) -> &mut f64),
}

/// The slave, its address space and the registry's sources.
pub struct XcpNode {
    pub slave: Slave,
    pub space: Space,
    pub(crate) sources: Vec<Source>,
    pub(crate) targets: Vec<Target>,
    pub(crate) forward: usize,
    /// The CAN IDs, where XCP runs on CAN.
    pub can: Option<(FrameId, FrameId)>,
    /// The session's transport.
    pub(crate) via: Via,
    /// Packets for the CAN side, and for the UDP side.
    pub(crate) can_out: Vec<Vec<u8>>,
    pub(crate) udp_out: Vec<Vec<u8>>,
    /// Control steps since the start (the 10 ms event's count).
    pub(crate) steps: u64,
    pub(crate) steps_per_10ms: u64,
    pub(crate) daq_buf: Vec<Vec<u8>>,
    /// The last `CAL_LOG_KEPT` calibration changes, oldest first.
    pub log: std::collections::VecDeque<CalChange>,
    /// Calibration changes since the start (the log keeps the last ones).
    pub changes: u64,
    /// The measurements a running DAQ list samples (filled each step).
    pub(crate) hot: Vec<usize>,
    /// The A2L text (`GET_ID` 4 uploads it).
    pub a2l: String,
    pub(crate) settings: XcpSettings,
    pub(crate) epk: String,
}

impl XcpNode {
    /// The slave for `registry` (its `sources` and `targets`) with the
    /// configuration's values as the reference page; `forward` is the
    /// strategy's count of forward gears.
    pub(crate) fn new(
        (registry, sources, targets): (Registry, Vec<Source>, Vec<Target>),
        reference: Vec<u8>,
        forward: usize,
        settings: &XcpSettings,
        seed_entropy: [u8; 32],
    ) -> Self {
        let epk = format!(
            "tcu-emu {} {:016X}",
            env!("CARGO_PKG_VERSION"),
            registry.fingerprint() ^ page_hash(&reference)
        );
        let events = events(settings);
        let space = Space::new(registry, reference, &epk);
        let a2l = a2l_text(&space, &epk, settings, &events);
        let max_cto = CAN_MAX_CTO;
        let steps_per_10ms = ((0.01 / settings.control_period_s).round() as u64).max(1);
        Self {
            slave: Slave::new(SlaveParams {
                max_cto,
                max_dto: u16::from(max_cto),
                events,
                protected: RES_CAL_PAG | RES_DAQ | RES_STIM,
                a2l_name: "tcu_emu".into(),
                a2l: a2l.clone(),
                max_odt_entries: 1024,
                seed_entropy,
            }),
            space,
            sources,
            targets,
            forward,
            can: settings.can,
            via: Via::Can,
            can_out: Vec::new(),
            udp_out: Vec::new(),
            steps: 0,
            steps_per_10ms,
            daq_buf: Vec::new(),
            log: std::collections::VecDeque::new(),
            changes: 0,
            hot: Vec::new(),
            a2l,
            settings: settings.clone(),
            epk,
        }
    }

    /// The measurements that the running DAQ lists' entries touch.
    pub(crate) fn sampled_measurements(&self) -> Vec<usize> {
        let entries = self.slave.daq.running_entries();
        let base = crate::xcp::registry::MEASUREMENT_BASE;
        self.space
            .registry
            .measurements
            .iter()
            .enumerate()
            .filter(|(_, e)| {
                let span = e.span(base);
                entries.iter().any(|&(a, n)| {
                    let start = a.wrapping_sub(base) as usize;
                    start < span.end && start + usize::from(n) > span.start
                })
            })
            .map(|(i, _)| i)
            .collect()
    }

    /// The scheduler's wake-up period, s: the "wake" event's cycle, in
    /// the slave and its A2L (before any session).
    pub(crate) fn set_wake_period(&mut self, wake_s: f64) {
        self.settings.wake_period_s = wake_s;
        let events = events(&self.settings);
        self.a2l = self.a2l_text(&events);
        let mut params = self.slave.params().clone();
        params.events = events;
        params.a2l.clone_from(&self.a2l);
        self.slave = Slave::new(params);
    }

    fn a2l_text(&self, events: &[EventChannel]) -> String {
        a2l_text(&self.space, &self.epk, &self.settings, events)
    }

    /// A command from `via`; its response.
    pub(crate) fn command(
        &mut self,
        now_s: f64,
        via: Via,
        packet: &[u8],
        node_params: (&StrategyParams, &ThermalParams),
    ) -> Option<Vec<u8>> {
        let was = self.slave.connected();
        let (targets, forward) = (&self.targets, self.forward);
        let check = |space: &Space, page: &[u8]| {
            let (s, t) = page_params(space, targets, page, node_params);
            s.validate(forward).is_ok() && thermal_valid(&t)
        };
        if packet.first() == Some(&0xFF) {
            let (cto, dto) = match via {
                Via::Can => (CAN_MAX_CTO, u16::from(CAN_MAX_CTO)),
                Via::Udp => (UDP_MAX_CTO, UDP_MAX_DTO),
            };
            self.slave.set_packet_limits(cto, dto);
        }
        let r = self.slave.command(now_s, packet, &mut self.space, &check);
        if self.slave.connected() && (!was || packet.first() == Some(&0xFF)) {
            self.via = via;
        }
        r
    }

    /// The packets of the CAN session as frames.
    pub(crate) fn can_frames(&mut self, out: &mut Vec<Frame>) {
        if let Some((_, slave_id)) = self.can {
            for p in self.can_out.drain(..) {
                out.push(Frame {
                    id: slave_id,
                    data: p,
                    fd: false,
                });
            }
        } else {
            self.can_out.clear();
        }
    }

    pub(crate) fn take_udp(&mut self, out: &mut Vec<Vec<u8>>) {
        out.append(&mut self.udp_out);
    }

    /// A response for `via`'s queue.
    pub(crate) fn queue(&mut self, via: Via, packet: Vec<u8>) {
        match via {
            Via::Can => self.can_out.push(packet),
            Via::Udp => self.udp_out.push(packet),
        }
    }

    pub(crate) fn fire(&mut self, event: usize, now_s: f64) {
        self.daq_buf.clear();
        self.slave
            .event(event, now_s, &self.space, &mut self.daq_buf);
        let via = self.via;
        for p in self.daq_buf.drain(..) {
            match via {
                Via::Can => self.can_out.push(p),
                Via::Udp => self.udp_out.push(p),
            }
        }
    }

    /// The wake-up event.
    pub(crate) fn wake(&mut self, now_s: f64) {
        if self.slave.connected() {
            self.fire(EVENT_WAKE, now_s);
        }
    }
}

pub(crate) fn events(s: &XcpSettings) -> Vec<EventChannel> {
    let ms = |period_s: f64| {
        let us = (period_s * 1e6).round();
        if us <= 0.0 {
            (0, 0)
        } else if us % 1000.0 == 0.0 && us / 1000.0 <= 255.0 {
            ((us / 1000.0) as u8, 6)
        } else if us <= 255.0 {
            (us as u8, 3)
        } else {
            (((us / 10.0).round().min(255.0)) as u8, 4)
        }
    };
    let ev = |name: &str, (cycle, unit): (u8, u8), priority| EventChannel {
        name: name.into(),
        cycle,
        unit,
        priority,
    };
    vec![
        ev("step", ms(s.control_period_s), 0),
        ev("10ms", (10, 6), 0),
        ev("wake", ms(s.wake_period_s), 0),
        ev("shift", (0, 0), 0),
    ]
}

pub(crate) fn a2l_text(
    space: &Space,
    epk: &str,
    settings: &XcpSettings,
    events: &[EventChannel],
) -> String {
    let raw = |id: FrameId| id.raw | if id.extended { 0x8000_0000 } else { 0 };
    a2l::write(
        &space.registry,
        &Description {
            name: "tcu_emu",
            comment: "tcu-emu: the TCU of a 6-speed AMT (emulated)",
            epk,
            xcp: Some(a2l::XcpInterface {
                events,
                can: settings.can.map(|(m, s)| (raw(m), raw(s), CAN_MAX_CTO)),
                udp: settings.udp.map(|a| (a, UDP_MAX_CTO, UDP_MAX_DTO)),
                tcp: settings.tcp.map(|a| (a, UDP_MAX_CTO, UDP_MAX_DTO)),
                baudrate: None,
                max_daq: crate::xcp::daq::MAX_LISTS as u16,
            }),
        },
    )
}

pub(crate) fn page_hash(page: &[u8]) -> u64 {
    page.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3)
    })
}

pub(crate) fn thermal_valid(t: &ThermalParams) -> bool {
    t.clutch_recover_degc < t.clutch_limit_degc && t.oil_recover_degc < t.oil_limit_degc
}

/// The strategy's and the thermal model's parameters with `page`'s
/// values over `base`'s.
pub(crate) fn page_params(
    space: &Space,
    targets: &[Target],
    page: &[u8],
    (strategy, thermal): (&StrategyParams, &ThermalParams),
) -> (StrategyParams, ThermalParams) {
    let mut s = strategy.clone();
    let mut t = thermal.clone();
    for (i, target) in targets.iter().enumerate() {
        let v = |k: usize| space.value_on(page, i, k);
        match *target {
            Target::Upshift | Target::Downshift => {
                let table = if matches!(target, Target::Upshift) {
                    &mut s.upshift_kmh
                } else {
                    &mut s.downshift_kmh
                };
                for (k, row) in table.iter_mut().enumerate() {
                    *row = [v(2 * k), v(2 * k + 1)];
                }
            }
            Target::PhaseTimeout => {
                for k in 0..3 {
                    s.phase_timeout_s[k] = v(k);
                }
            }
            Target::Strategy(f) => *f(&mut s) = v(0),
            Target::Thermal(f) => *f(&mut t) = v(0),
        }
    }
    (s, t)
}

/// How many calibration changes the log keeps (the count goes on).
pub const CAL_LOG_KEPT: usize = 256;

/// One calibration change, as the control step took it.
#[derive(Debug, Clone, PartialEq)]
pub struct CalChange {
    /// Simulated time of the step that took it, s.
    pub at_s: f64,
    /// The registry entry (A2L name).
    pub name: String,
    /// The element of a CURVE or MAP (row-major), 0 for a VALUE.
    pub element: usize,
    pub old: f64,
    pub new: f64,
}

/// The ECU's page, as bytes.
pub(crate) fn ecu_page_bytes(space: &Space) -> Vec<u8> {
    let reg = &space.registry;
    let mut page = vec![0; reg.calibration_size()];
    for (i, e) in reg.characteristics.iter().enumerate() {
        let span = e.span(crate::xcp::registry::CALIBRATION_BASE);
        let size = e.dtype.size();
        for k in 0..e.shape.elements() {
            let at = span.start + k * size;
            e.dtype.encode(space.value(i, k), &mut page[at..at + size]);
        }
    }
    page
}

/// Whether a strategy event is one of the shift event channel's.
pub(crate) fn is_shift_event(e: &StrategyEvent) -> bool {
    matches!(
        e,
        StrategyEvent::ShiftStarted { .. }
            | StrategyEvent::PhaseEntered { .. }
            | StrategyEvent::ShiftDone { .. }
    )
}
