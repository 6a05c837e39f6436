//! The dashboard's driver controls (issue 27): selector, pedal, brake and
//! paddles set from the page, driven as [`Pedals`] so that the driver tool's
//! own code sends them as the bench's `DRV_*` frames with their E2E. Pure.

use std::sync::{Arc, Mutex, PoisonError};

use serde::Deserialize;

use crate::peers::cycle::Driver;
use crate::peers::pedals::Pedals;
use crate::tcu::types::Selector;

/// How long a paddle pull lasts, s (the driver tool's cycle points last
/// 0.1 s and more).
pub const PADDLE_PULSE_S: f64 = 0.2;

/// A change asked for by the page (`POST /api/drive`, JSON); what is left
/// out is kept.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DriveRequest {
    /// `P`, `R`, `N`, `D` or `M`.
    pub selector: Option<String>,
    /// Accelerator pedal, % (0..=100).
    pub pedal_pct: Option<f64>,
    /// Brake pedal, % (0..=100); above 0 the brake switch is on.
    pub brake_pct: Option<f64>,
    /// `up` or `down`: one pull of [`PADDLE_PULSE_S`].
    pub paddle: Option<String>,
}

/// Why a drive request was refused.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DriveError {
    #[error("selector {0:?}: one of P, R, N, D, M")]
    Selector(String),
    #[error("{what} = {value}: must be within 0..=100 %")]
    Percent { what: &'static str, value: f64 },
    #[error("paddle {0:?}: up or down")]
    Paddle(String),
}

/// What the page's controls are set to.
#[derive(Clone, Debug, PartialEq)]
pub struct LiveControls {
    pub selector: Selector,
    pub pedal_pct: f64,
    pub brake_pct: f64,
    /// A pull asked for and not yet begun: `true` up.
    pub paddle: Option<bool>,
}

impl Default for LiveControls {
    /// Parked, feet off, as a car is when a bench engineer takes over.
    fn default() -> Self {
        Self {
            selector: Selector::P,
            pedal_pct: 0.0,
            brake_pct: 0.0,
            paddle: None,
        }
    }
}

impl LiveControls {
    /// Applies `req` whole, or nothing of it.
    pub fn apply(&mut self, req: &DriveRequest) -> Result<(), DriveError> {
        let mut next = self.clone();
        if let Some(s) = &req.selector {
            next.selector =
                Selector::from_letter(s).ok_or_else(|| DriveError::Selector(s.clone()))?;
        }
        for (what, value, slot) in [
            ("pedal_pct", req.pedal_pct, &mut next.pedal_pct),
            ("brake_pct", req.brake_pct, &mut next.brake_pct),
        ] {
            if let Some(v) = value {
                if !(0.0..=100.0).contains(&v) {
                    return Err(DriveError::Percent { what, value: v });
                }
                *slot = v;
            }
        }
        if let Some(p) = &req.paddle {
            next.paddle = Some(match p.as_str() {
                "up" => true,
                "down" => false,
                _ => return Err(DriveError::Paddle(p.clone())),
            });
        }
        *self = next;
        Ok(())
    }
}

/// The controls as a driver tool's pedals: for ever, as the page sets them.
pub struct LivePedals {
    controls: Arc<Mutex<LiveControls>>,
    /// The pull under way: up, and until when (s from the drive's start).
    pull: Option<(bool, f64)>,
}

impl LivePedals {
    #[must_use]
    pub fn new(controls: Arc<Mutex<LiveControls>>) -> Self {
        Self {
            controls,
            pull: None,
        }
    }
}

impl Pedals for LivePedals {
    fn duration_s(&self) -> f64 {
        f64::INFINITY
    }

    fn driver(&mut self, t_s: f64, _speed_kmh: f64, _dt_s: f64) -> Driver {
        let c = {
            let mut c = self.controls.lock().unwrap_or_else(PoisonError::into_inner);
            if let Some(up) = c.paddle.take() {
                self.pull = Some((up, t_s + PADDLE_PULSE_S));
            }
            c.clone()
        };
        let pull = self
            .pull
            .filter(|(_, until)| t_s < *until)
            .map(|(up, _)| up);
        if pull.is_none() {
            self.pull = None;
        }
        Driver {
            pedal_pct: c.pedal_pct,
            brake: c.brake_pct > 0.0,
            brake_pct: c.brake_pct,
            selector: c.selector,
            paddle_up: pull == Some(true),
            paddle_down: pull == Some(false),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_request_is_applied_whole_or_not_at_all() {
        let mut c = LiveControls::default();
        let ok = DriveRequest {
            selector: Some("D".into()),
            pedal_pct: Some(30.0),
            ..DriveRequest::default()
        };
        c.apply(&ok).expect("valid");
        assert_eq!((c.selector, c.pedal_pct), (Selector::D, 30.0));
        let bad = DriveRequest {
            selector: Some("R".into()),
            brake_pct: Some(150.0),
            ..DriveRequest::default()
        };
        assert_eq!(
            c.apply(&bad),
            Err(DriveError::Percent {
                what: "brake_pct",
                value: 150.0
            })
        );
        assert_eq!(c.selector, Selector::D, "nothing of a refused request");
        assert!(matches!(
            c.apply(&DriveRequest {
                selector: Some("X".into()),
                ..DriveRequest::default()
            }),
            Err(DriveError::Selector(_))
        ));
    }

    #[test]
    fn a_paddle_pull_lasts_its_pulse() {
        let controls = Arc::new(Mutex::new(LiveControls::default()));
        let mut p = LivePedals::new(Arc::clone(&controls));
        assert!(!p.driver(1.0, 0.0, 0.01).paddle_up);
        controls
            .lock()
            .expect("lock")
            .apply(&DriveRequest {
                paddle: Some("up".into()),
                ..DriveRequest::default()
            })
            .expect("up");
        assert!(p.driver(1.01, 0.0, 0.01).paddle_up);
        assert!(p.driver(1.01 + PADDLE_PULSE_S - 0.01, 0.0, 0.01).paddle_up);
        assert!(!p.driver(1.01 + PADDLE_PULSE_S + 0.01, 0.0, 0.01).paddle_up);
        assert!(!p.driver(2.0, 0.0, 0.01).paddle_down);
    }
}
