//! The XCP address space: a table of segments made from the registry, with
//! no pointer into the program's memory. Measurements are a byte image the
//! node fills each control step; the calibration segment has two pages,
//! the reference (the configuration, read-only) and the working page (RAM,
//! written by DOWNLOAD within each entry's limits); the EPK is a string.

use super::error::ErrorCode;
use super::registry::{CALIBRATION_BASE, EPK_BASE, Entry, MEASUREMENT_BASE, Registry};

/// The calibration segment's pages.
pub const REFERENCE_PAGE: u8 = 0;
pub const WORKING_PAGE: u8 = 1;

/// One change of a calibration element, kept for the log and for UDS.
#[derive(Clone, Debug, PartialEq)]
pub struct CalChange {
    /// The entry's name, and the element's index in it.
    pub name: String,
    pub element: usize,
    pub old: f64,
    pub new: f64,
}

/// The address space.
#[derive(Clone, Debug)]
pub struct Space {
    pub registry: Registry,
    measurements: Vec<u8>,
    /// Reference and working page.
    pages: [Vec<u8>; 2],
    /// The page the ECU runs on, and the page a master reads and writes.
    ecu_page: u8,
    xcp_page: u8,
    epk: Vec<u8>,
    /// The ECU's page changed since [`take_changed`](Space::take_changed).
    changed: bool,
    changes: Vec<CalChange>,
}

/// Decides whether a whole calibration page is one the ECU can run on (a
/// schedule that would hunt is refused though each value is in range).
pub type PageCheck<'a> = &'a dyn Fn(&Space, &[u8]) -> bool;

impl Space {
    /// The space for `registry`, its reference page `reference` (the
    /// configuration's values, `registry.calibration_size()` bytes), the
    /// working page a copy of it, both the ECU's and the master's page the
    /// working page.
    #[must_use]
    pub fn new(registry: Registry, reference: Vec<u8>, epk: &str) -> Self {
        let measurements = vec![0; registry.measurement_size()];
        Self {
            measurements,
            pages: [reference.clone(), reference],
            ecu_page: WORKING_PAGE,
            xcp_page: WORKING_PAGE,
            epk: epk.as_bytes().to_vec(),
            changed: false,
            changes: Vec::new(),
            registry,
        }
    }

    /// Stores measurement `index`'s element 0.
    /// A calibration page's bytes (0 the reference, 1 the working page).
    #[must_use]
    pub fn page(&self, page: u8) -> Option<&[u8]> {
        self.pages.get(usize::from(page)).map(Vec::as_slice)
    }

    pub fn set_measurement(&mut self, index: usize, value: f64) {
        let e = &self.registry.measurements[index];
        let span = e.span(MEASUREMENT_BASE);
        let dtype = e.dtype;
        dtype.encode(
            value,
            &mut self.measurements[span.start..span.start + dtype.size()],
        );
    }

    /// The value of calibration entry `index`, element `element`, on the
    /// ECU's page.
    #[must_use]
    pub fn value(&self, index: usize, element: usize) -> f64 {
        self.value_on(&self.pages[self.ecu_page as usize], index, element)
    }

    /// The value of entry `index`, element `element`, in `page`.
    #[must_use]
    pub fn value_on(&self, page: &[u8], index: usize, element: usize) -> f64 {
        let e = &self.registry.characteristics[index];
        let at = e.span(CALIBRATION_BASE).start + element * e.dtype.size();
        e.dtype.decode(&page[at..at + e.dtype.size()])
    }

    /// Whether the ECU's page changed since the last call (the node then
    /// takes every value again, at once).
    pub fn take_changed(&mut self) -> bool {
        std::mem::take(&mut self.changed)
    }

    /// The changes since the last call.
    pub fn take_changes(&mut self) -> Vec<CalChange> {
        std::mem::take(&mut self.changes)
    }

    #[must_use]
    pub fn ecu_page(&self) -> u8 {
        self.ecu_page
    }

    #[must_use]
    pub fn xcp_page(&self) -> u8 {
        self.xcp_page
    }

    /// Selects the pages (checked by the caller).
    pub fn set_pages(&mut self, ecu: Option<u8>, xcp: Option<u8>) {
        if let Some(p) = ecu
            && p != self.ecu_page
        {
            self.ecu_page = p;
            self.changed = true;
        }
        if let Some(p) = xcp {
            self.xcp_page = p;
        }
    }

    /// The bytes at `address..address + len` (extension 0), from the
    /// master's page in the calibration segment; a range that leaves its
    /// segment is `ERR_OUT_OF_RANGE`.
    pub fn read(&self, address: u32, len: usize) -> Result<&[u8], ErrorCode> {
        let (base, bytes): (u32, &[u8]) = if address >= EPK_BASE {
            (EPK_BASE, &self.epk)
        } else if address >= CALIBRATION_BASE {
            (CALIBRATION_BASE, &self.pages[self.xcp_page as usize])
        } else {
            (MEASUREMENT_BASE, &self.measurements)
        };
        let start = address.checked_sub(base).ok_or(ErrorCode::OutOfRange)? as usize;
        bytes
            .get(start..start.checked_add(len).ok_or(ErrorCode::OutOfRange)?)
            .ok_or(ErrorCode::OutOfRange)
    }

    /// Writes `data` at `address` on the master's page. Only the working
    /// page of the calibration segment is writable, and only with values
    /// inside every touched element's limits and a page `check` accepts;
    /// otherwise nothing changes.
    pub fn write(&mut self, address: u32, data: &[u8], check: PageCheck) -> Result<(), ErrorCode> {
        if !(CALIBRATION_BASE..EPK_BASE).contains(&address) {
            return Err(if (MEASUREMENT_BASE..CALIBRATION_BASE).contains(&address) {
                ErrorCode::WriteProtected
            } else {
                ErrorCode::OutOfRange
            });
        }
        if self.xcp_page == REFERENCE_PAGE {
            return Err(ErrorCode::WriteProtected);
        }
        let start = (address - CALIBRATION_BASE) as usize;
        let end = start + data.len();
        let page = &self.pages[WORKING_PAGE as usize];
        if end > page.len() {
            return Err(ErrorCode::OutOfRange);
        }
        let mut staged = page.clone();
        staged[start..end].copy_from_slice(data);
        let touched = touched(&self.registry.characteristics, start..end);
        for &(index, element) in &touched {
            let e = &self.registry.characteristics[index];
            let v = self.value_on(&staged, index, element);
            if !(v.is_finite() && v >= e.min && v <= e.max) {
                return Err(ErrorCode::OutOfRange);
            }
        }
        if !check(self, &staged) {
            return Err(ErrorCode::OutOfRange);
        }
        for (index, element) in touched {
            let old = self.value_on(&self.pages[WORKING_PAGE as usize], index, element);
            let new = self.value_on(&staged, index, element);
            if old.to_bits() != new.to_bits() {
                self.changes.push(CalChange {
                    name: self.registry.characteristics[index].name.clone(),
                    element,
                    old,
                    new,
                });
            }
        }
        self.pages[WORKING_PAGE as usize] = staged;
        if self.ecu_page == WORKING_PAGE {
            self.changed = true;
        }
        Ok(())
    }

    /// Copies page `from` onto page `to` (only the working page is
    /// writable).
    pub fn copy_page(&mut self, from: u8, to: u8, check: PageCheck) -> Result<(), ErrorCode> {
        if to == REFERENCE_PAGE {
            return Err(ErrorCode::WriteProtected);
        }
        let data = self.pages[from as usize].clone();
        self.write(CALIBRATION_BASE, &data, check).or_else(|e| {
            // An empty calibration segment copies trivially.
            if data.is_empty() { Ok(()) } else { Err(e) }
        })
    }
}

/// The (entry, element) pairs whose bytes overlap `bytes` (page offsets).
fn touched(entries: &[Entry], bytes: std::ops::Range<usize>) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for (i, e) in entries.iter().enumerate() {
        let span = e.span(CALIBRATION_BASE);
        if span.end <= bytes.start || span.start >= bytes.end {
            continue;
        }
        let size = e.dtype.size();
        for k in 0..e.shape.elements() {
            let s = span.start + k * size;
            if s < bytes.end && s + size > bytes.start {
                out.push((i, k));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::xcp::registry::Spec;

    fn space() -> Space {
        let mut r = Registry::default();
        r.measure(Spec::float("w_e", "rad/s", 0.0, 1000.0));
        r.calibrate(Spec::float("kp", "1/Nm", 0.0, 1.0));
        r.calibrate(Spec::float("tau", "s", 0.01, 1.0));
        let mut page = vec![0; r.calibration_size()];
        page[0..4].copy_from_slice(&0.002f32.to_le_bytes());
        page[4..8].copy_from_slice(&0.1f32.to_le_bytes());
        Space::new(r, page, "EPK")
    }

    #[test]
    fn an_out_of_range_value_changes_nothing() {
        let mut s = space();
        let ok: PageCheck = &|_, _| true;
        assert_eq!(
            s.write(CALIBRATION_BASE + 4, &5.0f32.to_le_bytes(), ok),
            Err(ErrorCode::OutOfRange)
        );
        assert!((s.value(1, 0) - 0.1).abs() < 1e-6);
        assert!(!s.take_changed());
        s.write(CALIBRATION_BASE + 4, &0.2f32.to_le_bytes(), ok)
            .expect("in range");
        assert!(s.take_changed());
        assert!((s.value(1, 0) - 0.2).abs() < 1e-6);
        assert_eq!(s.take_changes().len(), 1);
    }

    #[test]
    fn measurements_and_the_reference_page_are_write_protected() {
        let mut s = space();
        let ok: PageCheck = &|_, _| true;
        assert_eq!(
            s.write(MEASUREMENT_BASE, &[0; 4], ok),
            Err(ErrorCode::WriteProtected)
        );
        s.set_pages(None, Some(REFERENCE_PAGE));
        assert_eq!(
            s.write(CALIBRATION_BASE, &0.1f32.to_le_bytes(), ok),
            Err(ErrorCode::WriteProtected)
        );
    }

    #[test]
    fn a_read_past_its_segment_is_refused() {
        let s = space();
        assert!(s.read(MEASUREMENT_BASE, 4).is_ok());
        assert_eq!(s.read(MEASUREMENT_BASE + 2, 4), Err(ErrorCode::OutOfRange));
        assert_eq!(s.read(EPK_BASE, 3).expect("epk"), b"EPK");
        assert_eq!(s.read(0x100, 1), Err(ErrorCode::OutOfRange));
    }

    #[test]
    fn a_page_the_check_refuses_is_not_written() {
        let mut s = space();
        let never: PageCheck = &|_, _| false;
        assert_eq!(
            s.write(CALIBRATION_BASE, &0.5f32.to_le_bytes(), never),
            Err(ErrorCode::OutOfRange)
        );
        assert!((s.value(0, 0) - 0.002).abs() < 1e-6);
    }
}
