//! The A2L (ASAM MCD-2 MC 1.7.1) of a registry, written with the `a2lfile`
//! crate's typed model (not string formatting): PROJECT/MODULE, MOD_PAR
//! with the EPK and its address, MOD_COMMON, the MEASUREMENTs, the
//! CHARACTERISTICs (VALUE, CURVE, MAP with fixed axes), COMPU_METHODs and
//! COMPU_VTABs, RECORD_LAYOUTs and the MEMORY_SEGMENTs; and IF_DATA XCP
//! (protocol layer, DAQ and its EVENTs, XCP on CAN and on UDP/IP), which
//! the crate holds in generic form: its text is parsed by the crate
//! against the A2ML it goes with (`xcp.aml`), so a mistake in it fails
//! here, not in a tool.

use std::fmt::Write as _;

use a2lfile::{
    A2lObjectNameSetter, AddrEpk, AddrType, AlignmentByte, AlignmentFloat32Ieee, AlignmentLong,
    AlignmentWord, AxisDescr, AxisDescrAttribute, ByteOrder, ByteOrderEnum, Characteristic,
    CharacteristicType, CompuMethod, CompuTabRef, CompuVtab, ConversionType, DataType as A2lType,
    EcuAddress, Epk, FixAxisParList, FncValues, IndexMode, Measurement, MemoryAttribute,
    MemorySegment, MemoryType, ModCommon, ModPar, PhysUnit, PrgType, RecordLayout,
    ValuePairsStruct,
};

use super::registry::{
    CALIBRATION_BASE, Conversion, DataType, EPK_BASE, Entry, MEASUREMENT_BASE, Registry, Shape,
};
use super::slave::EventChannel;

/// What the A2L says beside the registry.
#[derive(Clone, Debug)]
pub struct Description<'a> {
    /// PROJECT and MODULE name.
    pub name: &'a str,
    pub comment: &'a str,
    /// The EPK string (also readable at [`EPK_BASE`]).
    pub epk: &'a str,
    /// The slave's transports and events (IF_DATA XCP); `None`: no IF_DATA.
    pub xcp: Option<XcpInterface<'a>>,
}

/// The IF_DATA XCP of the A2L.
#[derive(Clone, Debug)]
pub struct XcpInterface<'a> {
    pub events: &'a [EventChannel],
    /// XCP on CAN: the master's ID (CMD/STIM), the slave's
    /// (RES/ERR/EV/SERV/DAQ), bit 31 set for an extended ID; MAX_CTO.
    pub can: Option<(u32, u32, u8)>,
    /// XCP on UDP: the address, MAX_CTO, MAX_DTO.
    pub udp: Option<(std::net::SocketAddr, u8, u16)>,
    /// XCP on TCP: the same.
    pub tcp: Option<(std::net::SocketAddr, u8, u16)>,
    /// The CAN bit rate, bit/s, when known.
    pub baudrate: Option<u32>,
    pub max_daq: u16,
}

/// The A2ML that the IF_DATA follows.
pub const XCP_A2ML: &str = include_str!("xcp.aml");

/// The protocol layer with these packet limits (the timeouts: T1 is the
/// command's, 2 s; the others 0, unused).
fn protocol_layer(cto: u8, dto: u16) -> String {
    let mut s = format!(
        "/begin PROTOCOL_LAYER 0x0100 2000 2000 0 0 0 0 0 {cto} {dto} BYTE_ORDER_MSB_LAST ADDRESS_GRANULARITY_BYTE\n"
    );
    for cmd in OPTIONAL_COMMANDS {
        s.push_str("  OPTIONAL_CMD ");
        s.push_str(cmd);
        s.push('\n');
    }
    // Master block mode: a DOWNLOAD of up to 255 bytes in MAX_CTO - 2
    // byte pieces (GET_COMM_MODE_INFO's MAX_BS), no minimum separation.
    let max_bs = 255usize.div_ceil(usize::from(cto) - 2).min(255);
    let _ = writeln!(s, "  COMMUNICATION_MODE_SUPPORTED BLOCK MASTER {max_bs} 0");
    s.push_str("/end PROTOCOL_LAYER\n");
    s
}

/// The optional commands the slave answers (`slave.rs`).
const OPTIONAL_COMMANDS: &[&str] = &[
    "GET_COMM_MODE_INFO",
    "GET_ID",
    "GET_SEED",
    "UNLOCK",
    "SET_MTA",
    "UPLOAD",
    "SHORT_UPLOAD",
    "BUILD_CHECKSUM",
    "DOWNLOAD",
    "DOWNLOAD_NEXT",
    "SHORT_DOWNLOAD",
    "SET_CAL_PAGE",
    "GET_CAL_PAGE",
    "GET_PAG_PROCESSOR_INFO",
    "COPY_CAL_PAGE",
    "CLEAR_DAQ_LIST",
    "SET_DAQ_PTR",
    "WRITE_DAQ",
    "SET_DAQ_LIST_MODE",
    "GET_DAQ_LIST_MODE",
    "START_STOP_DAQ_LIST",
    "START_STOP_SYNCH",
    "GET_DAQ_CLOCK",
    "GET_DAQ_PROCESSOR_INFO",
    "GET_DAQ_RESOLUTION_INFO",
    "GET_DAQ_EVENT_INFO",
    "FREE_DAQ",
    "ALLOC_DAQ",
    "ALLOC_ODT",
    "ALLOC_ODT_ENTRY",
];

/// An A2L string literal of `text` (quotes and backslashes escaped).
fn quoted(text: &str) -> String {
    format!("\"{}\"", text.replace('\\', "\\\\").replace('"', "\\\""))
}

/// The IF_DATA XCP text (parsed against [`XCP_A2ML`] by `write`).
fn if_data_text(x: &XcpInterface) -> String {
    let (cto, dto) = x.can.map_or((8, 8), |(_, _, c)| (c, u16::from(c)));
    let mut s = String::from("/begin IF_DATA XCP\n");
    s.push_str(&protocol_layer(cto, dto));
    let _ = writeln!(
        s,
        "/begin DAQ DYNAMIC {} {} 0 OPTIMISATION_TYPE_DEFAULT ADDRESS_EXTENSION_FREE IDENTIFICATION_FIELD_TYPE_ABSOLUTE GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE {} NO_OVERLOAD_INDICATION",
        x.max_daq,
        x.events.len(),
        (dto - 1).min(255)
    );
    s.push_str("  PRESCALER_SUPPORTED\n");
    s.push_str("  /begin TIMESTAMP_SUPPORTED 1 SIZE_DWORD UNIT_1US /end TIMESTAMP_SUPPORTED\n");
    for (i, e) in x.events.iter().enumerate() {
        let short: String = e.name.chars().take(8).collect();
        let _ = writeln!(
            s,
            "  /begin EVENT {} {} {i} DAQ 255 {} {} {} /end EVENT",
            quoted(&e.name),
            quoted(&short),
            e.cycle,
            e.unit,
            e.priority
        );
    }
    s.push_str("/end DAQ\n");
    if let Some((master, slave, _)) = x.can {
        let _ = write!(
            s,
            "/begin XCP_ON_CAN 0x0100\n  CAN_ID_MASTER 0x{master:X}\n  CAN_ID_SLAVE 0x{slave:X}\n"
        );
        if let Some(b) = x.baudrate {
            let _ = writeln!(s, "  BAUDRATE {b}");
        }
        s.push_str("/end XCP_ON_CAN\n");
    }
    for (block, eth) in [("XCP_ON_UDP_IP", x.udp), ("XCP_ON_TCP_IP", x.tcp)] {
        let Some((addr, cto, dto)) = eth else {
            continue;
        };
        let _ = write!(
            s,
            "/begin {block} 0x0100 {} {} {}\n{}/end {block}\n",
            addr.port(),
            // ADDRESS holds a dotted IPv4 address (15 characters).
            if addr.is_ipv4() {
                "ADDRESS"
            } else {
                "HOST_NAME"
            },
            quoted(&addr.ip().to_string()),
            protocol_layer(cto, dto)
        );
    }
    s.push_str("/end IF_DATA\n");
    s
}

/// The A2ML and the IF_DATA XCP, parsed by the crate against that A2ML.
/// Why the IF_DATA XCP text did not make its blocks (a bug in this file,
/// caught by its tests).
#[derive(Debug, thiserror::Error)]
enum IfDataError {
    #[error("the A2ML and IF_DATA fragment does not parse: {0}")]
    Parse(String),
    #[error("the fragment lost its {0}")]
    Missing(&'static str),
    #[error("the IF_DATA XCP does not follow its A2ML")]
    Invalid,
}

fn xcp_blocks(x: &XcpInterface) -> Result<(a2lfile::A2ml, a2lfile::IfData), IfDataError> {
    let fragment = format!("/begin A2ML\n{XCP_A2ML}\n/end A2ML\n{}", if_data_text(x));
    let mut m =
        a2lfile::load_fragment(&fragment, None).map_err(|e| IfDataError::Parse(e.to_string()))?;
    let a2ml = m.a2ml.take().ok_or(IfDataError::Missing("A2ML"))?;
    let ifd = m.if_data.pop().ok_or(IfDataError::Missing("IF_DATA"))?;
    if !ifd.ifdata_valid {
        return Err(IfDataError::Invalid);
    }
    Ok((a2ml, ifd))
}

const IDENTITY: &str = "CM.Identity";

fn a2l_type(t: DataType) -> A2lType {
    match t {
        DataType::U8 => A2lType::Ubyte,
        DataType::U16 => A2lType::Uword,
        DataType::U32 => A2lType::Ulong,
        DataType::I16 => A2lType::Sword,
        DataType::I32 => A2lType::Slong,
        DataType::F32 => A2lType::Float32Ieee,
    }
}

fn layout_name(t: DataType) -> String {
    format!("RL.{}", t.a2l())
}

fn conversion_name(c: &Conversion) -> String {
    match c {
        Conversion::Identity => IDENTITY.into(),
        Conversion::Table { name, .. } => format!("CM.{name}"),
    }
}

fn measurement(e: &Entry) -> Measurement {
    let mut m = Measurement::new(
        e.name.clone(),
        e.description.clone(),
        a2l_type(e.dtype),
        conversion_name(&e.conversion),
        0,
        0.0,
        e.min,
        e.max,
    );
    m.ecu_address = Some(EcuAddress::new(e.address));
    if !e.unit.is_empty() {
        m.phys_unit = Some(PhysUnit::new(e.unit.into()));
    }
    m
}

fn axis(a: &super::registry::Axis) -> AxisDescr {
    let lo = a.points.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = a.points.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut d = AxisDescr::new(
        AxisDescrAttribute::FixAxis,
        "NO_INPUT_QUANTITY".into(),
        IDENTITY.into(),
        a.points.len() as u16,
        lo,
        hi,
    );
    let mut list = FixAxisParList::new();
    list.axis_pts_value_list.clone_from(&a.points);
    d.fix_axis_par_list = Some(list);
    if !a.unit.is_empty() {
        d.phys_unit = Some(PhysUnit::new(a.unit.into()));
    }
    d
}

fn characteristic(e: &Entry) -> Characteristic {
    let kind = match e.shape {
        Shape::Value => CharacteristicType::Value,
        Shape::Curve { .. } => CharacteristicType::Curve,
        Shape::Map { .. } => CharacteristicType::Map,
    };
    let mut c = Characteristic::new(
        e.name.clone(),
        e.description.clone(),
        kind,
        e.address,
        layout_name(e.dtype),
        0.0,
        conversion_name(&e.conversion),
        e.min,
        e.max,
    );
    match &e.shape {
        Shape::Value => {}
        Shape::Curve { x } => c.axis_descr.push(axis(x)),
        Shape::Map { x, y } => {
            c.axis_descr.push(axis(x));
            c.axis_descr.push(axis(y));
        }
    }
    if !e.unit.is_empty() {
        c.phys_unit = Some(PhysUnit::new(e.unit.into()));
    }
    c
}

/// The COMPU_METHODs, COMPU_VTABs and RECORD_LAYOUTs the entries name.
fn conversions_and_layouts(registry: &Registry, module: &mut a2lfile::Module) {
    module.compu_method.push(CompuMethod::new(
        IDENTITY.into(),
        "physical value = raw value".into(),
        ConversionType::Identical,
        "%10.4".into(),
        String::new(),
    ));
    let mut tables: Vec<(&str, &[(u32, &str)])> = Vec::new();
    let mut types: Vec<DataType> = Vec::new();
    for e in registry
        .measurements
        .iter()
        .chain(&registry.characteristics)
    {
        if let Conversion::Table { name, rows } = &e.conversion
            && !tables.iter().any(|t| t.0 == *name)
        {
            tables.push((name, rows));
        }
    }
    for e in &registry.characteristics {
        if !types.contains(&e.dtype) {
            types.push(e.dtype);
        }
    }
    for (name, rows) in tables {
        let mut cm = CompuMethod::new(
            format!("CM.{name}"),
            format!("{name} by name"),
            ConversionType::TabVerb,
            "%3.0".into(),
            String::new(),
        );
        cm.compu_tab_ref = Some(CompuTabRef::new(format!("VT.{name}")));
        module.compu_method.push(cm);
        let mut vt = CompuVtab::new(
            format!("VT.{name}"),
            format!("{name} names"),
            ConversionType::TabVerb,
            rows.len() as u16,
        );
        vt.value_pairs = rows
            .iter()
            .map(|(v, s)| ValuePairsStruct::new(f64::from(*v), (*s).into()))
            .collect();
        module.compu_vtab.push(vt);
    }
    for t in types {
        let mut rl = RecordLayout::new(layout_name(t));
        rl.fnc_values = Some(FncValues::new(
            1,
            a2l_type(t),
            IndexMode::RowDir,
            AddrType::Direct,
        ));
        module.record_layout.push(rl);
    }
}

/// The A2L text of `registry`.
#[must_use]
pub fn write(registry: &Registry, d: &Description) -> String {
    let mut file = a2lfile::new();
    file.project.name = d.name.into();
    file.project.long_identifier = d.comment.into();
    let module = &mut file.project.module[0];
    module.set_name(d.name.into());
    module.long_identifier = d.comment.into();

    let mut par = ModPar::new(d.comment.into());
    par.epk = Some(Epk::new(d.epk.into()));
    par.addr_epk.push(AddrEpk::new(EPK_BASE));
    for (name, base, size, kind) in [
        (
            "Measurements",
            MEASUREMENT_BASE,
            registry.measurement_size(),
            PrgType::Variables,
        ),
        (
            "Calibration",
            CALIBRATION_BASE,
            registry.calibration_size(),
            PrgType::Data,
        ),
        ("EpkString", EPK_BASE, d.epk.len(), PrgType::Reserved),
    ] {
        par.memory_segment.push(MemorySegment::new(
            name.into(),
            String::new(),
            kind,
            MemoryType::Ram,
            MemoryAttribute::Intern,
            base,
            size as u32,
            [-1; 5],
        ));
    }
    module.mod_par = Some(par);

    let mut common = ModCommon::new(String::new());
    common.byte_order = Some(ByteOrder::new(ByteOrderEnum::MsbLast));
    common.alignment_byte = Some(AlignmentByte::new(1));
    common.alignment_word = Some(AlignmentWord::new(2));
    common.alignment_long = Some(AlignmentLong::new(4));
    common.alignment_float32_ieee = Some(AlignmentFloat32Ieee::new(4));
    module.mod_common = Some(common);

    conversions_and_layouts(registry, module);
    for e in &registry.measurements {
        module.measurement.push(measurement(e));
    }
    for e in &registry.characteristics {
        module.characteristic.push(characteristic(e));
    }
    if let Some(x) = &d.xcp {
        // The text is this file's own: a failure is a bug here, caught by
        // the tests, never by a user's input.
        let (a2ml, ifd) = xcp_blocks(x).expect("IF_DATA XCP follows xcp.aml");
        module.a2ml = Some(a2ml);
        module.if_data.push(ifd);
    }
    file.write_to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::xcp::registry::{Axis, Spec};

    #[test]
    fn the_a2l_loads_back_and_passes_a2lfiles_check() {
        let mut r = Registry::default();
        r.measure(Spec::float("w_e", "rad/s", 0.0, 1000.0).describe("engine speed"));
        r.measure(Spec::states("phase", "Phase", &[(0, "None"), (1, "I")]));
        r.calibrate(Spec::float("kp", "1/Nm", 0.0, 1.0));
        r.calibrate(Spec::float("up", "km/h", 0.0, 250.0).shaped(Shape::Map {
            x: Axis {
                quantity: "pedal",
                unit: "%",
                points: vec![0.0, 100.0],
            },
            y: Axis {
                quantity: "gear",
                unit: "",
                points: vec![1.0, 2.0],
            },
        }));
        let text = write(
            &r,
            &Description {
                name: "tcu_emu",
                comment: "test",
                epk: "EPK 1",
                xcp: Some(XcpInterface {
                    events: &[EventChannel {
                        name: "step \"1 ms\"".into(),
                        cycle: 1,
                        unit: 6,
                        priority: 0,
                    }],
                    can: Some((0x7F0, 0x8000_1234, 8)),
                    udp: Some(("127.0.0.1:5555".parse().expect("address"), 255, 1024)),
                    tcp: Some(("127.0.0.1:5556".parse().expect("address"), 255, 1024)),
                    baudrate: Some(500_000),
                    max_daq: 16,
                }),
            },
        );
        let (file, log) = a2lfile::load_from_string(&text, None, true).expect("loads");
        assert!(log.is_empty(), "{log:?}");
        let problems = file.check();
        assert!(problems.is_empty(), "{problems:?}\n{text}");
        let m = &file.project.module[0];
        assert_eq!(m.measurement.len(), 2);
        assert_eq!(m.characteristic.len(), 2);
        assert!(text.contains("EPK \"EPK 1\""), "{text}");
        assert!(m.a2ml.is_some());
        assert_eq!(m.if_data.len(), 1);
        assert!(m.if_data[0].ifdata_valid, "{text}");
        assert!(text.contains("CAN_ID_SLAVE 0x80001234"), "{text}");
        let v6 = XcpInterface {
            events: &[],
            can: None,
            udp: Some(("[::1]:5555".parse().expect("address"), 255, 1024)),
            tcp: None,
            baudrate: None,
            max_daq: 1,
        };
        assert!(xcp_blocks(&v6).is_ok(), "{}", if_data_text(&v6));
        assert!(
            text.contains("XCP_ON_UDP_IP 0x100 5555") || text.contains("XCP_ON_UDP_IP 0x0100 5555"),
            "{text}"
        );
    }
}
