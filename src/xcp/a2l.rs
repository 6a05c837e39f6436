//! The A2L (ASAM MCD-2 MC 1.7.1) of a registry, written with the `a2lfile`
//! crate's typed model (not string formatting): PROJECT/MODULE, MOD_PAR
//! with the EPK and its address, MOD_COMMON, the MEASUREMENTs, the
//! CHARACTERISTICs (VALUE, CURVE, MAP with fixed axes), COMPU_METHODs and
//! COMPU_VTABs, RECORD_LAYOUTs and the MEMORY_SEGMENTs.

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

/// What the A2L says beside the registry.
#[derive(Clone, Debug)]
pub struct Description<'a> {
    /// PROJECT and MODULE name.
    pub name: &'a str,
    pub comment: &'a str,
    /// The EPK string (also readable at [`EPK_BASE`]).
    pub epk: &'a str,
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
        ("EPK", EPK_BASE, d.epk.len(), PrgType::Reserved),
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
    }
}
