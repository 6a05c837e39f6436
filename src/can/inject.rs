//! Fault injection for the user's tests: what can be done to the TCU's own
//! transmitted messages, and the one-line command language that the
//! control socket (`tcu-emu inject`) and UDS `RoutineControl` 0x0301 both
//! speak. Pure: parsing here, applying in the node.
//!
//! ```text
//! stop MESSAGE                  stop sending it
//! freeze-counter MESSAGE        send its E2E counter unchanged
//! corrupt-crc MESSAGE           send its checksum with every bit flipped
//! delay MESSAGE MS              send each frame MS ms after its slot (its data then)
//! hold MESSAGE.SIGNAL VALUE     send the signal at VALUE (physical)
//! clutch-temp DEGC              set the clutch's temperature (once)
//! actuator FAULT [VALUE]        a fault in the plant's actuators, for the
//!                               TCU's monitors to find: clutch-stuck,
//!                               clutch-slow FACTOR, shift-stuck,
//!                               shift-slow FACTOR, pressure FRACTION,
//!                               clutch-sensor MM, shift-sensor MM (an
//!                               offset on the position sensor), healthy
//! clear [MESSAGE]               end the injections (of MESSAGE)
//! clear-dtc                     clear the DTC memory (as UDS 0x14 FFFFFF)
//! list                          the injections in force
//! ```

/// What is done to one transmitted message.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TxFaults {
    pub stop: bool,
    pub freeze_counter: bool,
    pub corrupt_crc: bool,
    /// Each frame leaves this long after its slot, s.
    pub delay_s: f64,
    /// Signals (index in the message) sent at a fixed physical value.
    pub holds: Vec<(usize, f64)>,
}

impl TxFaults {
    #[must_use]
    pub fn any(&self) -> bool {
        *self != Self::default()
    }
}

/// A parsed command.
#[derive(Clone, Debug, PartialEq)]
pub enum Command {
    Stop(String),
    FreezeCounter(String),
    CorruptCrc(String),
    Delay {
        message: String,
        delay_s: f64,
    },
    Hold {
        message: String,
        signal: String,
        value: f64,
    },
    ClutchTemp(f64),
    Actuator(ActuatorInjection),
    Clear(Option<String>),
    /// Every DTC cleared, as UDS `ClearDiagnosticInformation` of all groups.
    ClearDtc,
    List,
}

/// A fault put into the plant's actuators.
#[derive(Copy, Clone, Debug, PartialEq)]
pub enum ActuatorInjection {
    ClutchStuck,
    /// Speed as a fraction of the healthy one, 0..1.
    ClutchSlow(f64),
    ShiftStuck,
    ShiftSlow(f64),
    /// Supply pressure as a fraction of nominal, 0..1.
    Pressure(f64),
    /// Offset on the clutch position sensor, mm.
    ClutchSensor(f64),
    /// Offset on the shift position sensor, mm.
    ShiftSensor(f64),
    /// Every actuator fault removed.
    Healthy,
}

const ACTUATOR_USAGE: &str = "actuator clutch-stuck | clutch-slow FACTOR | shift-stuck | shift-slow FACTOR | pressure FRACTION | clutch-sensor MM | shift-sensor MM | healthy";

/// Why a command was refused.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum InjectError {
    #[error(
        "empty command (stop, freeze-counter, corrupt-crc, delay, hold, clutch-temp, actuator, clear, list)"
    )]
    Empty,
    #[error(
        "unknown command {0:?} (stop, freeze-counter, corrupt-crc, delay, hold, clutch-temp, actuator, clear, list)"
    )]
    Unknown(String),
    #[error("{command}: expected {expected}")]
    Usage {
        command: &'static str,
        expected: &'static str,
    },
    #[error("{0:?} is not a message this TCU sends")]
    NotSent(String),
    #[error("{message} has no signal {signal:?}")]
    NoSignal { message: String, signal: String },
    #[error("{message} is not protected: it has no {what}")]
    Unprotected { message: String, what: &'static str },
    #[error("{message}.{signal} cannot hold that value: {why}")]
    Unencodable {
        message: String,
        signal: String,
        why: String,
    },
    #[error("this process takes no fault injections")]
    NotSupported,
    #[error("{what} {value:?} is not a number within {range}")]
    Value {
        what: &'static str,
        value: String,
        range: &'static str,
    },
}

fn number(
    what: &'static str,
    v: &str,
    range: &'static str,
    ok: impl Fn(f64) -> bool,
) -> Result<f64, InjectError> {
    v.parse::<f64>()
        .ok()
        .filter(|x| x.is_finite() && ok(*x))
        .ok_or_else(|| InjectError::Value {
            what,
            value: v.to_string(),
            range,
        })
}

/// Parses one command line.
pub fn parse(line: &str) -> Result<Command, InjectError> {
    let words: Vec<&str> = line.split_whitespace().collect();
    let usage = |command, expected| InjectError::Usage { command, expected };
    let Some((&verb, args)) = words.split_first() else {
        return Err(InjectError::Empty);
    };
    Ok(match (verb, args) {
        ("stop", [m]) => Command::Stop((*m).to_string()),
        ("stop", _) => return Err(usage("stop", "stop MESSAGE")),
        ("freeze-counter", [m]) => Command::FreezeCounter((*m).to_string()),
        ("freeze-counter", _) => return Err(usage("freeze-counter", "freeze-counter MESSAGE")),
        ("corrupt-crc", [m]) => Command::CorruptCrc((*m).to_string()),
        ("corrupt-crc", _) => return Err(usage("corrupt-crc", "corrupt-crc MESSAGE")),
        ("delay", [m, ms]) => Command::Delay {
            message: (*m).to_string(),
            delay_s: number("delay", ms, "0..=10000 ms", |x| {
                (0.0..=10_000.0).contains(&x)
            })? * 1e-3,
        },
        ("delay", _) => return Err(usage("delay", "delay MESSAGE MS")),
        ("hold", [ms, v]) => {
            let (message, signal) = ms
                .split_once('.')
                .ok_or_else(|| usage("hold", "hold MESSAGE.SIGNAL VALUE"))?;
            Command::Hold {
                message: message.to_string(),
                signal: signal.to_string(),
                value: number("value", v, "finite numbers", |_| true)?,
            }
        }
        ("hold", _) => return Err(usage("hold", "hold MESSAGE.SIGNAL VALUE")),
        ("clutch-temp", [t]) => {
            Command::ClutchTemp(number("clutch-temp", t, "-40..=600 degC", |x| {
                (-40.0..=600.0).contains(&x)
            })?)
        }
        ("clutch-temp", _) => return Err(usage("clutch-temp", "clutch-temp DEGC")),
        ("actuator", [what, rest @ ..]) => {
            let fraction = |what: &'static str| -> Result<f64, InjectError> {
                match rest {
                    [v] => number(what, v, "0..=1", |x| (0.0..=1.0).contains(&x)),
                    _ => Err(usage("actuator", ACTUATOR_USAGE)),
                }
            };
            let offset = |what: &'static str| -> Result<f64, InjectError> {
                match rest {
                    [v] => number(what, v, "-20..=20 mm", |x| (-20.0..=20.0).contains(&x)),
                    _ => Err(usage("actuator", ACTUATOR_USAGE)),
                }
            };
            Command::Actuator(match (*what, rest.is_empty()) {
                ("clutch-stuck", true) => ActuatorInjection::ClutchStuck,
                ("shift-stuck", true) => ActuatorInjection::ShiftStuck,
                ("healthy", true) => ActuatorInjection::Healthy,
                ("clutch-slow", _) => ActuatorInjection::ClutchSlow(fraction("clutch-slow")?),
                ("shift-slow", _) => ActuatorInjection::ShiftSlow(fraction("shift-slow")?),
                ("pressure", _) => ActuatorInjection::Pressure(fraction("pressure")?),
                ("clutch-sensor", _) => ActuatorInjection::ClutchSensor(offset("clutch-sensor")?),
                ("shift-sensor", _) => ActuatorInjection::ShiftSensor(offset("shift-sensor")?),
                _ => return Err(usage("actuator", ACTUATOR_USAGE)),
            })
        }
        ("actuator", _) => return Err(usage("actuator", ACTUATOR_USAGE)),
        ("clear", []) => Command::Clear(None),
        ("clear", [m]) => Command::Clear(Some((*m).to_string())),
        ("clear", _) => return Err(usage("clear", "clear [MESSAGE]")),
        ("list", []) => Command::List,
        ("clear-dtc", []) => Command::ClearDtc,
        ("list", _) => return Err(usage("list", "list")),
        (other, _) => return Err(InjectError::Unknown(other.to_string())),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_parse_and_bad_ones_say_why() {
        assert_eq!(
            parse("stop TCU_Status"),
            Ok(Command::Stop("TCU_Status".into()))
        );
        assert_eq!(
            parse("  delay TCU_Status 30 "),
            Ok(Command::Delay {
                message: "TCU_Status".into(),
                delay_s: 0.03
            })
        );
        assert_eq!(
            parse("hold TCU_Status.GearActual 3"),
            Ok(Command::Hold {
                message: "TCU_Status".into(),
                signal: "GearActual".into(),
                value: 3.0
            })
        );
        assert_eq!(parse("clear"), Ok(Command::Clear(None)));
        assert_eq!(parse("clear-dtc"), Ok(Command::ClearDtc));
        assert_eq!(parse(""), Err(InjectError::Empty));
        assert!(matches!(parse("explode X"), Err(InjectError::Unknown(_))));
        assert!(matches!(
            parse("delay X -3"),
            Err(InjectError::Value { .. })
        ));
        assert!(matches!(
            parse("delay X NaN"),
            Err(InjectError::Value { .. })
        ));
        assert!(matches!(parse("hold X 3"), Err(InjectError::Usage { .. })));
        assert!(matches!(parse("stop"), Err(InjectError::Usage { .. })));
        assert!(parse("clutch-temp 900").is_err());
        assert_eq!(
            parse("actuator pressure 0.4"),
            Ok(Command::Actuator(ActuatorInjection::Pressure(0.4)))
        );
        assert_eq!(
            parse("actuator clutch-stuck"),
            Ok(Command::Actuator(ActuatorInjection::ClutchStuck))
        );
        assert!(matches!(
            parse("actuator pressure 1.5"),
            Err(InjectError::Value { .. })
        ));
        for bad in [
            "actuator",
            "actuator clutch-stuck 3",
            "actuator melt",
            "actuator shift-slow",
        ] {
            assert!(
                matches!(parse(bad), Err(InjectError::Usage { .. })),
                "{bad}"
            );
        }
    }
}
