//! Gearbox layout and parameters: plain data with units, defaults and
//! validation. The paper's 6-speed box (wheels 1-2 idle on the secondary
//! shaft, 3-6 on the primary) plus a reverse gear through an idler is the
//! default; any other layout is just another value.

use serde::Deserialize;

/// The shaft that carries a gear pair's idle (loose) wheel; its
/// synchronizer couples the wheel to that shaft.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Shaft {
    /// Idle on the primary (input) shaft, meshing with a wheel fixed on the
    /// secondary: `theta' = w_i - tau w_s`, synchronizer slip `w_p - w_i`.
    Primary,
    /// Idle on the secondary (output) shaft, meshing with a wheel fixed on the
    /// primary: `theta' = w_p - tau w_i`, synchronizer slip `w_i - w_s`.
    Secondary,
}

/// One gear pair.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GearPair {
    /// Name shown in traces ("1".."6", "R").
    pub name: String,
    /// `tau = r_s / r_p = w_p / w_s` when engaged; negative through a reverse idler.
    pub ratio: f64,
    /// Which shaft carries the idle wheel.
    pub idle_on: Shaft,
    /// Inertia of the idle wheel (with the reflected inertia of a reverse idler), kg m^2.
    pub inertia_kg_m2: f64,
    /// Viscous loss of the idle wheel, N m s/rad.
    pub viscous_nm_s_rad: f64,
    /// Mesh stiffness `h_i`, N m/rad (at the deflection coordinate).
    pub stiffness_nm_rad: f64,
    /// Backlash semi-amplitude `g_i`, rad.
    pub backlash_rad: f64,
    /// Mesh damping acting only in contact, N m s/rad (0 reproduces the paper).
    pub mesh_damping_nm_s_rad: f64,
    /// Cone synchronizer capacity while synchronizing, N m.
    pub sync_capacity_nm: f64,
}

/// The gearbox: two shafts and the gear pairs between them.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GearboxParams {
    /// Primary shaft with its fixed wheels (no clutch disc), kg m^2. Default 0.004.
    pub primary_inertia_kg_m2: f64,
    /// Secondary shaft with its fixed wheels and the final-drive pinion, kg m^2. Default 0.010.
    pub secondary_inertia_kg_m2: f64,
    /// Viscous loss of the primary shaft (bearings, churning), N m s/rad. Default 5e-4.
    pub primary_viscous_nm_s_rad: f64,
    /// Viscous loss of the secondary shaft, N m s/rad. Default 1e-3.
    pub secondary_viscous_nm_s_rad: f64,
    /// Drag torque of a released synchronizer (oil shear in the cone), N m. Default 0.4.
    pub sync_drag_nm: f64,
    /// Capacity of an engaged dog clutch (the gear is "in"), N m. Default 20000.
    pub dog_capacity_nm: f64,
    pub gears: Vec<GearPair>,
}

fn pair(name: &str, ratio: f64, idle_on: Shaft, inertia_kg_m2: f64) -> GearPair {
    GearPair {
        name: name.into(),
        ratio,
        idle_on,
        inertia_kg_m2,
        viscous_nm_s_rad: 1e-4,
        stiffness_nm_rad: 1.0e5,
        backlash_rad: 1.0e-3,
        mesh_damping_nm_s_rad: 2.0,
        sync_capacity_nm: 40.0,
    }
}

impl Default for GearboxParams {
    /// A passenger-car 6-speed box in the paper's layout. Ratios 3.6, 2.1,
    /// 1.4, 1.0, 0.8, 0.65 and reverse -3.3 (model-notes.md; typical of
    /// 200-300 N m boxes); wheel inertias 1e-3..6e-3 kg m^2 and mesh
    /// stiffness 1e5 N m/rad, the orders of magnitude of model-notes.md;
    /// cone capacity 40 N m with 0.4 N m drag when released, so that drag and
    /// viscous losses are the 5-7 % of the cone torque the notes measure.
    fn default() -> Self {
        Self {
            primary_inertia_kg_m2: 0.004,
            secondary_inertia_kg_m2: 0.010,
            primary_viscous_nm_s_rad: 5e-4,
            secondary_viscous_nm_s_rad: 1e-3,
            sync_drag_nm: 0.4,
            dog_capacity_nm: 20_000.0,
            gears: vec![
                pair("1", 3.6, Shaft::Secondary, 0.0060),
                pair("2", 2.1, Shaft::Secondary, 0.0040),
                pair("3", 1.4, Shaft::Primary, 0.0020),
                pair("4", 1.0, Shaft::Primary, 0.0015),
                pair("5", 0.8, Shaft::Primary, 0.0012),
                pair("6", 0.65, Shaft::Primary, 0.0010),
                pair("R", -3.3, Shaft::Secondary, 0.0050),
            ],
        }
    }
}

/// A parameter that cannot describe a physical gearbox.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {problem}")]
pub struct ParamError {
    /// Path of the field, e.g. `gears[2].ratio`.
    pub field: String,
    pub problem: String,
}

fn positive(field: &str, v: f64) -> Result<(), ParamError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ParamError {
            field: field.into(),
            problem: format!("must be a positive number, got {v}"),
        })
    }
}

fn non_negative(field: &str, v: f64) -> Result<(), ParamError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(ParamError {
            field: field.into(),
            problem: format!("must be zero or positive, got {v}"),
        })
    }
}

impl GearboxParams {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ParamError> {
        positive("primary_inertia_kg_m2", self.primary_inertia_kg_m2)?;
        positive("secondary_inertia_kg_m2", self.secondary_inertia_kg_m2)?;
        non_negative("primary_viscous_nm_s_rad", self.primary_viscous_nm_s_rad)?;
        non_negative(
            "secondary_viscous_nm_s_rad",
            self.secondary_viscous_nm_s_rad,
        )?;
        non_negative("sync_drag_nm", self.sync_drag_nm)?;
        positive("dog_capacity_nm", self.dog_capacity_nm)?;
        if self.gears.is_empty() {
            return Err(ParamError {
                field: "gears".into(),
                problem: "a gearbox needs at least one gear pair".into(),
            });
        }
        for (i, g) in self.gears.iter().enumerate() {
            let f = |name: &str| format!("gears[{i}].{name}");
            if !(g.ratio.is_finite() && g.ratio.abs() > 1e-6) {
                return Err(ParamError {
                    field: f("ratio"),
                    problem: format!("must be a non-zero finite number, got {}", g.ratio),
                });
            }
            positive(&f("inertia_kg_m2"), g.inertia_kg_m2)?;
            non_negative(&f("viscous_nm_s_rad"), g.viscous_nm_s_rad)?;
            positive(&f("stiffness_nm_rad"), g.stiffness_nm_rad)?;
            non_negative(&f("backlash_rad"), g.backlash_rad)?;
            non_negative(&f("mesh_damping_nm_s_rad"), g.mesh_damping_nm_s_rad)?;
            non_negative(&f("sync_capacity_nm"), g.sync_capacity_nm)?;
        }
        Ok(())
    }

    /// Index of the gear named `name`.
    #[must_use]
    pub fn gear_index(&self, name: &str) -> Option<usize> {
        self.gears.iter().position(|g| g.name == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::field_reassign_with_default)] // one field broken at a time
    fn default_is_valid_and_bad_fields_are_named() {
        GearboxParams::default().validate().expect("default valid");
        let mut p = GearboxParams::default();
        p.gears[2].ratio = 0.0;
        assert_eq!(
            p.validate().expect_err("zero ratio").field,
            "gears[2].ratio"
        );
        let mut p = GearboxParams::default();
        p.gears[0].backlash_rad = -1e-3;
        assert_eq!(
            p.validate().expect_err("negative").field,
            "gears[0].backlash_rad"
        );
        let mut p = GearboxParams::default();
        p.primary_inertia_kg_m2 = -1.0;
        assert_eq!(
            p.validate().expect_err("negative").field,
            "primary_inertia_kg_m2"
        );
        let mut p = GearboxParams::default();
        p.gears.clear();
        assert_eq!(p.validate().expect_err("empty").field, "gears");
        let mut p = GearboxParams::default();
        p.gears[1].inertia_kg_m2 = f64::NAN;
        assert_eq!(
            p.validate().expect_err("nan").field,
            "gears[1].inertia_kg_m2"
        );
    }
}
