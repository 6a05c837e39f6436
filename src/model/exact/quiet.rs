//! Whole-period pieces for quiet stretches.
//!
//! Between events the exact pieces are short (the stiffest mesh turns by
//! `event_step_rad` in one) only so that an event between their ends cannot
//! be missed. When the driveline is quiet, a longer piece of `QUIET_PIECES`
//! such pieces is taken in one product, with a bound that proves that
//! nothing changes inside it:
//!
//! With the forcing held, `x'' = A x'` and `x''' = A x''`: the second
//! derivative of the state obeys the homogeneous system, and the physical
//! energy `E(v) = 1/2 v^T P v` (kinetic energy of the free inertias, spring
//! energy of the meshes in contact, the damper and the axle) never grows
//! along the homogeneous flow of a passive driveline (checked per
//! configuration on its free coordinates: the growth rate of `E`, the top
//! eigenvalue of `L^-1 (P A + A^T P) L^-T` with `P = L L^T`, must stay below
//! 1e-6 per piece). So for every output `r = e^T x` of the checks,
//! `|r''(t)| <= nu sqrt(v0^T P v0)` on the whole piece, with `v0 = x''(0)` and
//! `nu^2 = e^T P^-1 e`, and `r` stays within `nu sqrt(v0^T P v0) H^2 / 8` of
//! its chord (the line between `r(0)` and `r(H)`). A piece whose every
//! margin, at both ends, exceeds that bound is exact and event-free;
//! otherwise the short pieces are taken as before. Configurations with a
//! mesh in the gap (a free wheel, no spring energy bounding it) get no quiet
//! piece.

use nalgebra::{DMatrix, SymmetricEigen};

use super::{Check, Config, Contact, Layout, Level, Nodes, Period, gemv_padded, padded};
use crate::model::driveline::Driveline;
use crate::model::kernel::{all_finite, sum_squares};

/// Short pieces per quiet piece (one 1 ms control period at the default
/// `event_step_rad`).
pub(super) const QUIET_PIECES: usize = 6;

/// What a configuration keeps of its linear system to build its quiet piece
/// on first use (with its level-0 piece: `e^{A h}` and `Psi(h) B`, pinned,
/// are that piece's state rows).
#[derive(Debug)]
pub(super) struct Source {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    /// Check outputs `ex x + ef f` (rows of the checks only).
    pub ex: DMatrix<f64>,
    pub ef: DMatrix<f64>,
}

/// The fused matrices of a quiet piece and the bound's constants.
///
/// Rows of the product: state at the end (`dim`), checks at the end
/// (`nc`), `L^T x''(0)` on the free coordinates (`m`), checks at the start
/// (`nc`). (The mesh rates and accelerations at the end that a following
/// short piece needs are computed only then.)
#[derive(Debug)]
pub(super) struct Quiet {
    pub p: Vec<f64>,
    pub q: Vec<f64>,
    pub stride: usize,
    pub rows: usize,
    /// Ledger nodes, as in a short level.
    pub nodes: Nodes,
    /// Rows of `L^T x''(0)` (`|.|^2 = x''^T P x''`) and of the checks at the
    /// start.
    energy_rows: std::ops::Range<usize>,
    start_checks: usize,
    /// Per mesh: the backlash and `nu` (the flank is the state's).
    mesh: Vec<(f64, f64)>,
    nu: Nu,
    /// `H^2 / 8`, s^2.
    chord: f64,
}

/// Free coordinates of a configuration (the ones not pinned to others) and
/// the energy form on them; `None` where a mesh is in the gap.
fn energy_form(dl: &Driveline, cfg: &Config) -> Option<(Vec<usize>, DMatrix<f64>)> {
    let gb = &dl.gearbox;
    let p = &dl.params;
    let n = gb.n;
    let l = Layout { n };
    if cfg.contact[..n].contains(&Contact::Gap) {
        return None;
    }
    let mut free: Vec<usize> = vec![0, 1];
    free.extend((0..n).filter(|&i| cfg.stuck >> i & 1 == 0).map(|i| 2 + i));
    let nz = free.len();
    free.extend((0..n).map(|i| l.th(i)));
    free.extend([l.thd(), l.tha()]);
    if cfg.engine != 0 {
        free.push(l.we());
    }
    if !cfg.clutch_stuck {
        free.push(l.wc());
    }
    if !cfg.wheel_stuck {
        free.push(l.wv());
    }
    let m = free.len();
    let mut pm = DMatrix::zeros(m, m);
    // Kinetic energy of the gearbox in z: J_T = diag(Delta1, Delta2, J_T2)
    // restricted to the free coordinates.
    for r in 0..nz {
        for c in 0..nz {
            pm[(r, c)] = gb.j_t[(free[r], free[c])];
        }
    }
    let (je, jc) = (p.engine_inertia_kg_m2, p.clutch_disc_inertia_kg_m2);
    for (k, &ix) in free.iter().enumerate().skip(nz) {
        pm[(k, k)] = if ix == l.we() {
            if cfg.clutch_stuck { je + jc } else { je }
        } else if ix == l.wc() {
            jc
        } else if ix == l.thd() {
            p.damper_stiffness_nm_rad
        } else if ix == l.tha() {
            p.axle_stiffness_nm_rad
        } else if ix == l.wv() {
            dl.wheel_inertia_eff()
        } else {
            gb.params.gears[ix - l.th(0)].stiffness_nm_rad
        };
    }
    Some((free, pm))
}

/// `e` (a row over `x`) on the free coordinates: pinned coordinates move
/// with the ones they are pinned to (a stuck clutch's disc with the crank) or
/// are held (stuck relative velocities, a held crank, held wheels).
fn on_free(l: Layout, cfg: &Config, free: &[usize], e: &[f64]) -> Vec<f64> {
    free.iter()
        .map(|&ix| {
            if ix == l.we() && cfg.clutch_stuck {
                e[ix] + e[l.wc()]
            } else {
                e[ix]
            }
        })
        .collect()
}

impl Source {
    /// The quiet piece of `cfg`, or `None` where the bound does not apply.
    pub(super) fn build(
        &self,
        dl: &Driveline,
        cfg: &Config,
        checks: &[Check],
        ledger: bool,
        level0: &Level,
    ) -> Option<Quiet> {
        let l = Layout { n: dl.gearbox.n };
        let (n, dim, nf) = (l.n, l.dim(), self.b.ncols());
        let rows_of =
            |m: &[f64], cols: usize| DMatrix::from_fn(dim, cols, |i, j| m[j * level0.stride + i]);
        let (phi_h, psib_h) = (rows_of(&level0.p, dim), rows_of(&level0.q, nf));
        let (free, pm) = energy_form(dl, cfg)?;
        if !self.passive(l, cfg, &free, &pm, dl.exact_step_s()) {
            return None;
        }
        let nu = self.nu(l, cfg, checks, &free, &pm)?;

        // e^{A H} and Psi(H) B for H = QUIET_PIECES h, by composing the
        // pinned short piece (x <- Phi x + Psi B f).
        let mut phi = DMatrix::<f64>::identity(dim, dim);
        let mut psib = DMatrix::<f64>::zeros(dim, nf);
        for _ in 0..QUIET_PIECES {
            psib = &phi_h * &psib + &psib_h;
            phi = &phi_h * &phi;
        }
        if !(all_finite(phi.as_slice()) && all_finite(psib.as_slice())) {
            return None;
        }
        let nc = checks.len();
        // `v^T P v = |L^T v_F|^2` (P = L L^T): the product gives `L^T x''(0)`
        // on the free coordinates directly.
        let m = free.len();
        let lt = pm.clone().cholesky()?.l().transpose();
        let sel = |mat: &DMatrix<f64>| {
            let cols = mat.ncols();
            &lt * DMatrix::from_fn(m, cols, |r, c| mat[(free[r], c)])
        };
        let rows = dim + nc + m + nc;
        let mut pmat = DMatrix::zeros(rows, dim);
        let mut qmat = DMatrix::zeros(rows, nf);
        pmat.rows_mut(0, dim).copy_from(&phi);
        qmat.rows_mut(0, dim).copy_from(&psib);
        pmat.rows_mut(dim, nc).copy_from(&(&self.ex * &phi));
        qmat.rows_mut(dim, nc)
            .copy_from(&(&self.ex * &psib + &self.ef));
        let w0 = dim + nc;
        pmat.rows_mut(w0, m).copy_from(&sel(&(&self.a * &self.a)));
        qmat.rows_mut(w0, m).copy_from(&sel(&(&self.a * &self.b)));
        pmat.rows_mut(w0 + m, nc).copy_from(&self.ex);
        qmat.rows_mut(w0 + m, nc).copy_from(&self.ef);
        let h = QUIET_PIECES as f64 * dl.exact_step_s();
        let stride = rows.div_ceil(8) * 8;
        let mesh = (0..n)
            .map(|i| (dl.gearbox.backlash_rad(i), nu.theta[i]))
            .collect();
        Some(Quiet {
            p: padded(&pmat, stride),
            q: padded(&qmat, stride),
            stride,
            rows,
            nodes: Nodes::new(&self.a, &self.b, l, cfg, h, ledger),
            energy_rows: w0..w0 + m,
            start_checks: w0 + m,
            mesh,
            nu,
            // (1 + 1e-6: the energy growth that `passive` lets through.)
            chord: h * h / 8.0 * (1.0 + 1e-6),
        })
    }
}

impl Source {
    /// Whether `E` never grows under `x' = A x` on the free coordinates
    /// (pinned ones follow): `P A_F + A_F^T P <= 0`.
    fn passive(
        &self,
        l: Layout,
        cfg: &Config,
        free: &[usize],
        pm: &DMatrix<f64>,
        dl_h: f64,
    ) -> bool {
        let m = free.len();
        let af = DMatrix::from_fn(m, m, |r, c| {
            let mut v = self.a[(free[r], free[c])];
            if free[c] == l.we() && cfg.clutch_stuck {
                v += self.a[(free[r], l.wc())];
            }
            v
        });
        let s = pm * &af + af.transpose() * pm;
        // In u = L^T v (P = L L^T): d|u|^2/dt = u^T L^-1 S L^-T u, so the
        // energy grows at most at the top eigenvalue of L^-1 S L^-T per
        // second. Passive to rounding: below 1e-6 over the piece, which
        // changes the bound by under 1e-6.
        let Some(chol) = pm.clone().cholesky() else {
            return false;
        };
        let l_inv = chol
            .l()
            .try_inverse()
            .unwrap_or_else(|| DMatrix::zeros(m, m));
        let sn = &l_inv * s * l_inv.transpose();
        let rate = SymmetricEigen::new(0.5 * (&sn + sn.transpose()))
            .eigenvalues
            .max();
        let h = QUIET_PIECES as f64 * dl_h;
        rate.is_finite() && rate * h <= 1e-6 && l_inv.iter().all(|v| v.is_finite())
    }

    /// `nu = sqrt(e^T P^-1 e)` of every output the bound watches.
    fn nu(
        &self,
        l: Layout,
        cfg: &Config,
        checks: &[Check],
        free: &[usize],
        pm: &DMatrix<f64>,
    ) -> Option<Nu> {
        let (n, dim) = (l.n, l.dim());
        let pinv = pm.clone().cholesky()?.inverse();
        let nu = |e: &[f64]| {
            let ef = nalgebra::DVector::from_vec(on_free(l, cfg, free, e));
            ef.dot(&(&pinv * &ef)).max(0.0).sqrt()
        };
        let unit = |ix: usize| {
            let mut e = vec![0.0; dim];
            e[ix] = 1.0;
            e
        };
        let mut slip = unit(l.we());
        slip[l.wc()] = -1.0;
        Some(Nu {
            theta: (0..n).map(|i| nu(&unit(l.th(i)))).collect(),
            z: (0..n).map(|i| nu(&unit(2 + i))).collect(),
            slip: nu(&slip),
            wheel: nu(&unit(l.wv())),
            crank: nu(&unit(l.we())),
            check: (0..checks.len())
                .map(|k| nu(self.ex.row(k).clone_owned().as_slice()))
                .collect(),
        })
    }
}

/// `nu` of the mesh deflections, the relative velocities (`z`), the clutch
/// slip `w_e - w_c`, the wheel and crank speeds, and the checks: an output's
/// second derivative is at most `nu sqrt(v^T P v)` (`v^T P v` in J/s^4).
#[derive(Debug)]
struct Nu {
    theta: Vec<f64>,
    z: Vec<f64>,
    slip: f64,
    wheel: f64,
    crank: f64,
    check: Vec<f64>,
}

impl Quiet {
    /// The product of the quiet piece: `y = P x + qf` (`qf = Q f`).
    pub(super) fn product(&self, x: &[f64], qf: &[f64], y: &mut [f64]) {
        gemv_padded(&self.p, self.stride, x, qf, y);
    }

    /// Whether the quiet piece from `x` to `y` (its product) provably stays
    /// in configuration `cfg`.
    pub(super) fn holds(
        &self,
        dl: &Driveline,
        cfg: &Config,
        checks: &[Check],
        per: &Period,
        x: &[f64],
        y: &[f64],
    ) -> bool {
        let l = Layout { n: dl.gearbox.n };
        let dim = l.dim();
        if !all_finite(&y[..self.rows]) {
            return false;
        }
        // sqrt(v0^T P v0), v0 = x''(0), times H^2/8: the chord bound per nu.
        let e2 = sum_squares(&y[self.energy_rows.clone()]);
        let bound = e2.sqrt() * self.chord;
        // A positive output stays positive: both ends clear the bound.
        let clear = |r0: f64, r1: f64, nu: f64| r0.min(r1) > nu * bound;
        for (i, &(g, nu)) in self.mesh.iter().enumerate() {
            let sign = match cfg.contact[i] {
                Contact::Drive => 1.0,
                Contact::Coast => -1.0,
                Contact::Gap => return false, // (no quiet piece is built then)
            };
            if !clear(sign * x[l.th(i)] - g, sign * y[l.th(i)] - g, nu) {
                return false;
            }
            if cfg.stuck >> i & 1 == 0 && per.cap[i] > 0.0 {
                let s = x[2 + i].signum();
                if !clear(s * x[2 + i], s * y[2 + i], self.nu.z[i]) {
                    return false;
                }
            }
        }
        let c0 = self.start_checks;
        for (k, c) in checks.iter().enumerate() {
            let cap = match c {
                Check::Sync(i) => per.cap[*i],
                Check::Clutch => per.clutch_cap,
                Check::Wheels => per.hold,
                Check::Crank => dl.params.engine_friction_nm,
            };
            let (r0, r1) = (y[c0 + k], y[dim + k]);
            if !clear(cap - r0.abs(), cap - r1.abs(), self.nu.check[k]) {
                return false;
            }
        }
        if !cfg.clutch_stuck && per.clutch_cap > 0.0 {
            let s = (x[l.we()] - x[l.wc()]).signum();
            if !clear(
                s * (x[l.we()] - x[l.wc()]),
                s * (y[l.we()] - y[l.wc()]),
                self.nu.slip,
            ) {
                return false;
            }
        }
        if !cfg.wheel_stuck {
            let s = x[l.wv()].signum();
            if !clear(s * x[l.wv()], s * y[l.wv()], self.nu.wheel) {
                return false;
            }
        }
        if cfg.engine != 0 {
            let s = f64::from(cfg.engine);
            if !clear(s * x[l.we()], s * y[l.we()], self.nu.crank) {
                return false;
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::super::{CacheInner, Mats, Scratch, configuration, expm_pair, forcing, load, pin};
    use super::*;
    use crate::model::driveline::{DrivelineInputs, DrivelineState};
    use crate::model::{DrivelineParams, SyncCommand};
    use std::sync::Arc;

    fn cruise_inputs(n: usize, t: f64) -> DrivelineInputs {
        let mut sync = vec![SyncCommand::Released; n];
        sync[3] = SyncCommand::Engaged;
        DrivelineInputs {
            combustion_torque_nm: 40.0,
            clutch_command: (t / 0.5).min(1.0),
            sync,
            brake_torque_nm: 0.0,
            grade_rad: 0.0,
        }
    }

    /// Launching in 1st with the clutch held half closed (it slips all along).
    fn slipping_inputs(n: usize, _t: f64) -> DrivelineInputs {
        let mut sync = vec![SyncCommand::Released; n];
        sync[0] = SyncCommand::Engaged;
        DrivelineInputs {
            combustion_torque_nm: 75.0,
            clutch_command: 0.45,
            sync,
            brake_torque_nm: 0.0,
            grade_rad: 0.0,
        }
    }

    type Inputs = fn(usize, f64) -> DrivelineInputs;

    /// A driveline cruising in 4th for 3 s, and the configuration it is in.
    fn cruising() -> (Driveline, DrivelineState, Config, Arc<Mats>) {
        settled(cruise_inputs, 3000)
    }

    /// The driveline after `ms` periods under `inputs` from 200 rad/s, and
    /// the configuration it is in (that of its last exact piece).
    fn settled(inputs: Inputs, ms: u32) -> (Driveline, DrivelineState, Config, Arc<Mats>) {
        let dl = Driveline::new(&DrivelineParams::default()).expect("valid");
        let mut st = dl.rest();
        st.w_engine_rad_s = 200.0;
        st.track_energy = false;
        let mut ev = Vec::new();
        for k in 0..ms {
            dl.step(
                &mut st,
                &inputs(dl.gearbox.n, f64::from(k) * 1e-3),
                1e-3,
                &mut ev,
            );
        }
        let inner: &CacheInner = st.exact.inner.as_deref().expect("exact cache");
        let (cfg, mats) = inner
            .scratch
            .resume
            .clone()
            .expect("ends in an exact piece");
        (dl, st, cfg, mats)
    }

    /// Tiny xorshift generator in [-1, 1) (the tests need no crate for it).
    fn noise(seed: &mut u64) -> f64 {
        *seed ^= *seed << 13;
        *seed ^= *seed >> 7;
        *seed ^= *seed << 17;
        (*seed >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }

    /// The exact trajectory from `x` in `samples` steps of `(phi, psib)`:
    /// its end, and whether the configuration holds at every sample.
    #[allow(clippy::too_many_arguments)]
    fn sampled(
        dl: &Driveline,
        cfg: &Config,
        mats: &Mats,
        per: &Period,
        (phi, psib): (&DMatrix<f64>, &DMatrix<f64>),
        samples: usize,
        x: &[f64],
        f: &[f64],
    ) -> (nalgebra::DVector<f64>, bool) {
        let l = Layout { n: dl.gearbox.n };
        let n = l.n;
        let fv = nalgebra::DVector::from_column_slice(f);
        let bf = psib * &fv;
        let mut xs = nalgebra::DVector::from_column_slice(x);
        let mut truth = true;
        for _ in 0..samples {
            xs = phi * &xs + &bf;
            for i in 0..n {
                let g = dl.gearbox.backlash_rad(i);
                let t = xs[l.th(i)];
                truth &= match cfg.contact[i] {
                    Contact::Drive => t > g,
                    Contact::Coast => t < -g,
                    Contact::Gap => t.abs() < g,
                };
                if cfg.stuck >> i & 1 == 0 && per.cap[i] > 0.0 {
                    truth &= xs[2 + i] * x[2 + i] > 0.0;
                }
            }
            let r = &mats.src.ex * &xs + &mats.src.ef * &fv;
            for (k, c) in mats.checks.iter().enumerate() {
                let cap = match c {
                    Check::Sync(i) => per.cap[*i],
                    Check::Clutch => per.clutch_cap,
                    Check::Wheels => per.hold,
                    Check::Crank => dl.params.engine_friction_nm,
                };
                truth &= r[k].abs() <= cap;
            }
            truth &= xs[l.wv()] * x[l.wv()] > 0.0 && xs[l.we()] > 0.0;
            if !cfg.clutch_stuck && per.clutch_cap > 0.0 {
                truth &= (xs[l.we()] - xs[l.wc()]) * (x[l.we()] - x[l.wc()]) > 0.0;
            }
        }
        (xs, truth)
    }

    #[test]
    fn the_quiet_bound_never_passes_a_piece_in_which_something_changes() {
        let (dl, st, cfg, mats) = cruising();
        bound_against_samples("cruise in 4th", cruise_inputs, &dl, &st, cfg, &mats);
    }

    #[test]
    fn the_quiet_bound_holds_with_a_slipping_clutch_too() {
        let (dl, st, cfg, mats) = settled(slipping_inputs, 1000);
        assert!(!cfg.clutch_stuck, "the clutch slips");
        bound_against_samples(
            "clutch slipping in 1st",
            slipping_inputs,
            &dl,
            &st,
            cfg,
            &mats,
        );
    }

    /// Perturbed states of `mats`' configuration around `st`: the bound
    /// never passes a period in which the sampled exact trajectory changes
    /// configuration, passes some, and refuses some that do change.
    fn bound_against_samples(
        name: &str,
        inputs: Inputs,
        dl: &Driveline,
        st: &DrivelineState,
        cfg: Config,
        mats: &Mats,
    ) {
        let l = Layout { n: dl.gearbox.n };
        let (n, dim) = (l.n, l.dim());
        let qt = mats
            .src
            .build(dl, &mats.shape, &mats.checks, false, &mats.levels[0])
            .unwrap_or_else(|| panic!("{name}: gets a quiet piece"));
        let h = dl.exact_step_s();
        let big_h = QUIET_PIECES as f64 * h;
        let u = inputs(n, 10.0);
        let per = Period::new(
            dl,
            st.clutch_engagement,
            &u,
            &super::super::Decays::new(dl, h, QUIET_PIECES),
        );
        // The exact trajectory sampled every H/600.
        let samples: usize = 600;
        let (mut phi, psi) = expm_pair(&mats.src.a, big_h / samples as f64);
        let mut psib = psi * &mats.src.b;
        pin(l, &cfg, &mut phi, &mut psib);
        let mut scratch = Scratch::default();
        scratch.size(n);
        let mut x0 = vec![0.0; dim];
        load(dl, st, &mut x0);
        let scale = |ix: usize| {
            if (l.th(0)..l.th(0) + n).contains(&ix) {
                2e-5 // rad: the flanks' preload is of this order
            } else if ix == l.thd() || ix == l.tha() {
                1e-3
            } else {
                1.0 // rad/s
            }
        };
        let mut seed = 0x2545_f491_4f6c_dd1d_u64;
        let (mut claimed, mut refused_true, mut refused_false, mut tried) = (0, 0, 0, 0);
        for trial in 0..600 {
            // Perturbations from 1e-6 to 10 times the scales above.
            let s = 10f64.powf(-6.0 + 7.0 * f64::from(trial) / 600.0);
            let mut x = x0.clone();
            for ix in 0..dim {
                if ix >= 2 && ix < n + 2 && cfg.stuck >> (ix - 2) & 1 == 1 {
                    continue; // stuck: exactly 0
                }
                x[ix] += s * scale(ix) * noise(&mut seed);
            }
            if cfg.clutch_stuck {
                x[l.wc()] = x[l.we()];
            }
            // Only states in the configuration (a perturbed contact is another).
            let mut probe = st.clone();
            super::super::store(dl, &mut probe, &x);
            if configuration(dl, &probe, &per.cap, per.clutch_cap) != Some(cfg) {
                continue;
            }
            tried += 1;
            let mut f = vec![0.0; l.nf()];
            forcing(dl, &cfg, &per, u.combustion_torque_nm, &x, &mut f);
            // The forcing on the configuration's own columns.
            let mut fr = vec![0.0; l.nf()];
            mats.fmap.reduce(&f, &mut fr);
            let f = &fr[..mats.fmap.kept.len()];
            let mut qf = vec![0.0; qt.stride];
            gemv_padded(&qt.q, qt.stride, f, &vec![0.0; qt.stride], &mut qf);
            let mut y = vec![0.0; qt.stride];
            qt.product(&x, &qf, &mut y);
            let claim = qt.holds(dl, &cfg, &mats.checks, &per, &x, &y);
            // The truth, sample by sample.
            let (xs, truth) = sampled(dl, &cfg, mats, &per, (&phi, &psib), samples, &x, f);
            // The quiet product lands where the fine samples do.
            let end_err = (0..dim)
                .map(|k| (xs[k] - y[k]).abs() / scale(k))
                .fold(0.0, f64::max);
            assert!(
                end_err < 1e-6,
                "{name}, trial {trial}: end state differs by {end_err}"
            );
            assert!(
                !claim || truth,
                "{name}, trial {trial} (s = {s:.1e}): bound passed a changing piece"
            );
            match (claim, truth) {
                (true, _) => claimed += 1,
                (false, true) => refused_true += 1,
                (false, false) => refused_false += 1,
            }
        }
        println!(
            "{name}: {tried} pieces in the configuration: {claimed} passed by the bound, {refused_true} refused though quiet, {refused_false} refused with a change inside"
        );
        // Not vacuous: small perturbations pass, large ones are caught.
        assert!(claimed >= tried / 5, "{name}: {claimed} of {tried}");
        assert!(
            refused_false >= tried / 10,
            "{name}: {refused_false} of {tried}"
        );
    }

    #[test]
    fn a_configuration_that_would_create_energy_gets_no_quiet_piece() {
        let (dl, _, _, mats) = cruising();
        let src = &mats.src;
        let source = |a: DMatrix<f64>| Source {
            a,
            b: src.b.clone(),
            ex: src.ex.clone(),
            ef: src.ef.clone(),
        };
        let level0 = &mats.levels[0];
        assert!(
            source(src.a.clone())
                .build(&dl, &mats.shape, &mats.checks, false, level0)
                .is_some()
        );
        // Negative damping on the crank: E grows, the bound would be unsound.
        let mut a = src.a.clone();
        let we = Layout { n: dl.gearbox.n }.we();
        a[(we, we)] += 1.0;
        assert!(
            source(a)
                .build(&dl, &mats.shape, &mats.checks, false, level0)
                .is_none()
        );
        // A configuration with a free wheel in the gap has no energy bound.
        let mut gap = mats.shape;
        gap.contact[0] = Contact::Gap;
        assert!(energy_form(&dl, &gap).is_none());
    }
}
