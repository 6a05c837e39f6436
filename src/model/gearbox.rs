//! The gearbox of the paper, equation (1), generalized to any layout:
//! `J w' = C - D^T F`, `theta' = G w`, with the congruent transformation
//! `w = T z` into main dynamics (z1, z2) and relative dynamics (the
//! synchronizer slips), and the stick/slip ("variable dynamic dimension")
//! algorithm in z. Pure: state, parameters, inputs and a step size in;
//! state and events out.
//!
//! Conventions (model-notes.md): `w = [w_p, w_1..w_n, w_s]`; gear `i` has
//! mesh deflection `theta_i` and synchronizer slip `v_i = (D w)_i`; mesh
//! torques enter as `-G^T f(theta)`, which makes the meshes power-neutral.
//! The relative coordinates are ordered by gear index (the paper orders them
//! z3..z6 = gears 3..6, z7, z8 = gears 1, 2); `D T = [0 | I]`.

use nalgebra::{DMatrix, DVector};

use super::params::{GearboxParams, ParamError, Shaft};

/// Matrices of one layout, built once.
#[derive(Clone, Debug)]
pub struct Gearbox {
    pub params: GearboxParams,
    /// Number of gear pairs.
    pub n: usize,
    /// Diagonal of `J`, kg m^2, order `[p, 1..n, s]`.
    pub j: DVector<f64>,
    /// Diagonal of the viscous matrix `B`, N m s/rad.
    pub b: DVector<f64>,
    /// `theta' = G w` (n x n+2).
    pub g: DMatrix<f64>,
    /// Synchronizer slips `v = D w` (n x n+2).
    pub d: DMatrix<f64>,
    /// `w = T z`.
    pub t: DMatrix<f64>,
    pub t_inv: DMatrix<f64>,
    /// `J_T = T^T J T` = diag(Delta1, Delta2, J_T2).
    pub j_t: DMatrix<f64>,
    /// Inertia of the primary cluster (shaft + wheels idle on it), kg m^2.
    pub delta1: f64,
    /// Inertia of the secondary cluster, kg m^2.
    pub delta2: f64,
    /// `A = J_T2^-1` (n x n).
    pub a: DMatrix<f64>,
    gt: DMatrix<f64>,
    tt: DMatrix<f64>,
}

/// Index of the primary shaft in `w`.
pub const P: usize = 0;

impl Gearbox {
    /// Builds the matrices; rejects invalid parameters naming the field.
    pub fn new(params: &GearboxParams) -> Result<Self, ParamError> {
        params.validate()?;
        let n = params.gears.len();
        let dim = n + 2;
        let s = n + 1;
        let mut j = DVector::zeros(dim);
        let mut b = DVector::zeros(dim);
        j[P] = params.primary_inertia_kg_m2;
        j[s] = params.secondary_inertia_kg_m2;
        b[P] = params.primary_viscous_nm_s_rad;
        b[s] = params.secondary_viscous_nm_s_rad;
        let mut g = DMatrix::zeros(n, dim);
        let mut d = DMatrix::zeros(n, dim);
        let mut t_inv = DMatrix::zeros(dim, dim);
        let (mut delta1, mut delta2) = (j[P], j[s]);
        for (i, gear) in params.gears.iter().enumerate() {
            let wi = i + 1;
            j[wi] = gear.inertia_kg_m2;
            b[wi] = gear.viscous_nm_s_rad;
            match gear.idle_on {
                Shaft::Secondary => {
                    g[(i, P)] = 1.0;
                    g[(i, wi)] = -gear.ratio;
                    d[(i, wi)] = 1.0;
                    d[(i, s)] = -1.0;
                    delta2 += gear.inertia_kg_m2;
                }
                Shaft::Primary => {
                    g[(i, wi)] = 1.0;
                    g[(i, s)] = -gear.ratio;
                    d[(i, P)] = 1.0;
                    d[(i, wi)] = -1.0;
                    delta1 += gear.inertia_kg_m2;
                }
            }
        }
        // z = T^-1 w: cluster-weighted mean speeds, then the slips.
        t_inv[(0, P)] = j[P] / delta1;
        t_inv[(1, s)] = j[s] / delta2;
        for (i, gear) in params.gears.iter().enumerate() {
            let row = match gear.idle_on {
                Shaft::Primary => (0, j[i + 1] / delta1),
                Shaft::Secondary => (1, j[i + 1] / delta2),
            };
            t_inv[(row.0, i + 1)] = row.1;
            for c in 0..dim {
                t_inv[(2 + i, c)] = d[(i, c)];
            }
        }
        let t = t_inv.clone().try_inverse().ok_or_else(|| ParamError {
            field: "gears".into(),
            problem: "the layout gives a singular transformation T".into(),
        })?;
        let j_t = t.transpose() * DMatrix::from_diagonal(&j) * &t;
        let j_t2 = j_t.view((2, 2), (n, n)).clone_owned();
        let a = j_t2.try_inverse().ok_or_else(|| ParamError {
            field: "gears".into(),
            problem: "J_T2 is singular".into(),
        })?;
        Ok(Self {
            params: params.clone(),
            n,
            gt: g.transpose(),
            tt: t.transpose(),
            j,
            b,
            g,
            d,
            t,
            t_inv,
            j_t,
            delta1,
            delta2,
            a,
        })
    }

    /// Index of the secondary shaft in `w`.
    #[must_use]
    pub fn s(&self) -> usize {
        self.n + 1
    }

    /// Natural frequency of each mesh in contact, rad/s:
    /// `omega_i^2 = h_i (G J^-1 G^T)_ii`.
    #[must_use]
    pub fn mesh_frequencies(&self) -> Vec<f64> {
        (0..self.n)
            .map(|i| {
                let inv_m: f64 = (0..self.n + 2)
                    .map(|k| self.g[(i, k)].powi(2) / self.j[k])
                    .sum();
                (self.params.gears[i].stiffness_nm_rad * inv_m).sqrt()
            })
            .collect()
    }

    /// The largest step that resolves the stiffest mesh: `0.1 / omega_max`
    /// (semi-implicit Euler is stable below `2 / omega`; a tenth of a radian
    /// per step keeps the mesh energy error to a few percent of the mesh's own
    /// energy), capped at `cap_s`.
    #[must_use]
    pub fn resolving_step(&self, cap_s: f64) -> f64 {
        let w = self.mesh_frequencies().into_iter().fold(0.0, f64::max);
        if w > 0.0 { (0.1 / w).min(cap_s) } else { cap_s }
    }

    /// Mesh torque `f_i(theta)`: spring with backlash, N m (no damping).
    #[must_use]
    pub fn spring(&self, i: usize, theta: f64) -> f64 {
        let gp = &self.params.gears[i];
        if theta > gp.backlash_rad {
            gp.stiffness_nm_rad * (theta - gp.backlash_rad)
        } else if theta < -gp.backlash_rad {
            gp.stiffness_nm_rad * (theta + gp.backlash_rad)
        } else {
            0.0
        }
    }

    /// Elastic energy stored in mesh `i`, J.
    #[must_use]
    pub fn spring_energy(&self, i: usize, theta: f64) -> f64 {
        let gp = &self.params.gears[i];
        let e = (theta.abs() - gp.backlash_rad).max(0.0);
        0.5 * gp.stiffness_nm_rad * e * e
    }

    /// The rigid-mode velocity vector of gear `k` engaged: no mesh deflects
    /// (`G r = 0`) and gear `k` does not slip (`(D r)_k = 0`); normalised to
    /// `w_p = 1`. The idle wheels of the other gears turn at their mesh speed.
    #[must_use]
    pub fn rigid_mode(&self, k: usize) -> DVector<f64> {
        let tau = self.params.gears[k].ratio;
        let mut r = DVector::zeros(self.n + 2);
        r[P] = 1.0;
        r[self.s()] = 1.0 / tau;
        for (i, g) in self.params.gears.iter().enumerate() {
            r[i + 1] = match g.idle_on {
                Shaft::Secondary => 1.0 / g.ratio,
                Shaft::Primary => g.ratio / tau,
            };
        }
        r
    }
}

/// Where each mesh is: in the backlash gap or in contact on one flank.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Contact {
    Gap,
    Drive,
    Coast,
}

/// Something that happened during a step (returned, not logged).
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    SyncLocked { gear: usize },
    SyncReleased { gear: usize },
    ContactChanged { gear: usize, contact: Contact },
    Diverged { what: String },
}

/// Integrated energy flows, J (all positive as defined).
#[derive(Copy, Clone, Debug, Default, PartialEq)]
pub struct EnergyLedger {
    /// Work of `C_p` on the primary minus work against `C_s` on the secondary.
    pub input_j: f64,
    pub viscous_j: f64,
    pub mesh_damping_j: f64,
    pub friction_j: f64,
}

/// State of the gearbox.
#[derive(Clone, Debug)]
pub struct GearboxState {
    /// Transformed velocities `z = T^-1 w`: the integrated variables.
    pub z: DVector<f64>,
    /// Mesh deflections, rad.
    pub theta: DVector<f64>,
    /// Synchronizer `i` is stuck (its slip `z[2+i]` is exactly 0).
    pub stuck: Vec<bool>,
    /// Slip direction used while a slipping variable sits at 0.
    dir: Vec<f64>,
    pub ledger: EnergyLedger,
    pub t_s: f64,
    /// Synchronizer friction torques of the last step, N m (positive opposes positive slip).
    pub sync_torque_nm: DVector<f64>,
}

/// Inputs held constant over a step.
#[derive(Clone, Debug, PartialEq)]
pub struct GearboxInputs {
    /// Torque on the primary shaft (from the clutch/damper), N m.
    pub c_p_nm: f64,
    /// Load torque on the secondary shaft, N m.
    pub c_s_nm: f64,
    /// Synchronizer capacity `K_i` per gear, N m.
    pub capacity_nm: Vec<f64>,
}

impl GearboxState {
    /// A state from physical speeds `w` (rad/s) and deflections (rad).
    /// Synchronizers whose slip is exactly zero start stuck.
    #[must_use]
    pub fn new(gb: &Gearbox, w: &DVector<f64>, theta: &DVector<f64>) -> Self {
        let mut z = &gb.t_inv * w;
        let slips = &gb.d * w;
        let mut stuck = vec![false; gb.n];
        for i in 0..gb.n {
            if slips[i] == 0.0 {
                z[2 + i] = 0.0;
                stuck[i] = true;
            }
        }
        Self {
            z,
            theta: theta.clone(),
            stuck,
            dir: vec![0.0; gb.n],
            ledger: EnergyLedger::default(),
            t_s: 0.0,
            sync_torque_nm: DVector::zeros(gb.n),
        }
    }

    /// Physical speeds `w = T z`, rad/s.
    #[must_use]
    pub fn w(&self, gb: &Gearbox) -> DVector<f64> {
        &gb.t * &self.z
    }

    /// Kinetic plus elastic energy, J.
    #[must_use]
    pub fn energy(&self, gb: &Gearbox) -> f64 {
        let w = self.w(gb);
        let kinetic: f64 = (0..w.len()).map(|i| 0.5 * gb.j[i] * w[i] * w[i]).sum();
        kinetic
            + (0..gb.n)
                .map(|i| gb.spring_energy(i, self.theta[i]))
                .sum::<f64>()
    }

    /// Synchronizer slips `v`, rad/s (exactly 0 while stuck).
    #[must_use]
    pub fn slips(&self) -> &[f64] {
        &self.z.as_slice()[2..]
    }
}

fn contact_of(gb: &Gearbox, i: usize, theta: f64) -> Contact {
    let g = gb.params.gears[i].backlash_rad;
    if theta > g {
        Contact::Drive
    } else if theta < -g {
        Contact::Coast
    } else {
        Contact::Gap
    }
}

/// Generalized torque `C` (without synchronizer friction) and the mesh
/// damping torques, at the current state.
fn torques(
    gb: &Gearbox,
    w: &DVector<f64>,
    theta: &DVector<f64>,
    u: &GearboxInputs,
) -> (DVector<f64>, DVector<f64>) {
    let thd = &gb.g * w;
    let mut f = DVector::zeros(gb.n);
    let mut fd = DVector::zeros(gb.n);
    for i in 0..gb.n {
        let spring = gb.spring(i, theta[i]);
        if spring != 0.0 {
            fd[i] = gb.params.gears[i].mesh_damping_nm_s_rad * thd[i];
        }
        f[i] = spring + fd[i];
    }
    let mut c = -(&gb.gt * f);
    for k in 0..w.len() {
        c[k] -= gb.b[k] * w[k];
    }
    c[P] += u.c_p_nm;
    let s = gb.s();
    c[s] -= u.c_s_nm;
    (c, fd)
}

fn sub(m: &DMatrix<f64>, rows: &[usize], cols: &[usize]) -> DMatrix<f64> {
    DMatrix::from_fn(rows.len(), cols.len(), |r, c| m[(rows[r], cols[c])])
}

/// Friction torques of the relative dynamics for relative torques `c`:
/// decides which stuck synchronizers stay stuck (releasing the worst
/// violator until all hold, model-notes.md) and returns `F`.
fn friction(
    gb: &Gearbox,
    c: &DVector<f64>,
    cap: &[f64],
    stuck: &mut [bool],
    dir: &mut [f64],
    events: &mut Vec<Event>,
) -> DVector<f64> {
    let n = gb.n;
    for i in 0..n {
        if stuck[i] && cap[i] <= 0.0 {
            stuck[i] = false;
            events.push(Event::SyncReleased { gear: i });
        }
    }
    loop {
        let s_set: Vec<usize> = (0..n).filter(|&i| stuck[i]).collect();
        let n_set: Vec<usize> = (0..n).filter(|&i| !stuck[i]).collect();
        let mut f = DVector::zeros(n);
        for &i in &n_set {
            f[i] = cap[i] * dir[i];
        }
        if s_set.is_empty() {
            return f;
        }
        let rhs_n = DVector::from_fn(n_set.len(), |r, _| c[n_set[r]] - f[n_set[r]]);
        let a_ss = sub(&gb.a, &s_set, &s_set);
        let a_sn = sub(&gb.a, &s_set, &n_set);
        let Some(chol) = a_ss.cholesky() else {
            // Cannot happen for an SPD A; release everything rather than panic.
            for &i in &s_set {
                stuck[i] = false;
            }
            continue;
        };
        let f_s = DVector::from_fn(s_set.len(), |r, _| c[s_set[r]]) + chol.solve(&(a_sn * rhs_n));
        let worst = s_set
            .iter()
            .enumerate()
            .map(|(r, &i)| (i, f_s[r], (f_s[r].abs() - cap[i]) / cap[i].max(1e-12)))
            .filter(|x| x.2 > 0.0)
            .max_by(|a, b| a.2.total_cmp(&b.2));
        match worst {
            None => {
                for (r, &i) in s_set.iter().enumerate() {
                    f[i] = f_s[r];
                }
                return f;
            }
            Some((i, fi, _)) => {
                stuck[i] = false;
                dir[i] = fi.signum();
                events.push(Event::SyncReleased { gear: i });
            }
        }
    }
}

impl Gearbox {
    /// One step of the paper's method (semi-implicit Euler in z with the
    /// stick/slip algorithm), step `h` seconds.
    pub fn step(&self, st: &mut GearboxState, u: &GearboxInputs, h: f64, events: &mut Vec<Event>) {
        let n = self.n;
        let w_old = st.w(self);
        let (c, fd) = torques(self, &w_old, &st.theta, u);
        let ct = &self.tt * &c;
        let c_rel = ct.rows(2, n).clone_owned();
        for i in 0..n {
            let zi = st.z[2 + i];
            if zi != 0.0 {
                st.dir[i] = zi.signum();
            } else if !st.stuck[i] {
                // Sitting at zero without sticking (no capacity): move with the torque.
                st.dir[i] = (self.a.row(i) * &c_rel)[0].signum();
            }
        }
        let f = friction(
            self,
            &c_rel,
            &u.capacity_nm,
            &mut st.stuck,
            &mut st.dir,
            events,
        );
        let z_rel_old = st.z.rows(2, n).clone_owned();
        let mut z_rel = &z_rel_old + h * (&self.a * (&c_rel - &f));
        for i in 0..n {
            if st.stuck[i] {
                z_rel[i] = 0.0;
            }
        }
        // Slipping variables that reach or cross zero: an impulse consistent
        // with A brings them (and keeps the stuck ones) exactly to 0; they are
        // then tested for sticking on the next step.
        let crossed: Vec<usize> = (0..n)
            .filter(|&i| {
                !st.stuck[i]
                    && u.capacity_nm[i] > 0.0
                    && z_rel_old[i] != 0.0
                    && z_rel[i] * z_rel_old[i] <= 0.0
            })
            .collect();
        if !crossed.is_empty() {
            let k_set: Vec<usize> = (0..n)
                .filter(|&i| st.stuck[i] || crossed.contains(&i))
                .collect();
            let a_kk = sub(&self.a, &k_set, &k_set);
            if let Some(chol) = a_kk.cholesky() {
                let target = DVector::from_fn(k_set.len(), |r, _| -z_rel[k_set[r]]);
                let p = chol.solve(&target);
                z_rel += sub(&self.a, &(0..n).collect::<Vec<_>>(), &k_set) * p;
            }
            for &i in &k_set {
                z_rel[i] = 0.0;
            }
            for &i in &crossed {
                st.stuck[i] = true;
                events.push(Event::SyncLocked { gear: i });
            }
        }
        // Main dynamics: no synchronizer friction enters here.
        st.z[0] += h * ct[0] / self.delta1;
        st.z[1] += h * ct[1] / self.delta2;
        // Friction work from the discrete impulse actually applied.
        let j_t2 = self.j_t.view((2, 2), (n, n));
        let phi = h * &c_rel - j_t2 * (&z_rel - &z_rel_old);
        st.ledger.friction_j += 0.5 * phi.dot(&(&z_rel + &z_rel_old));
        st.sync_torque_nm = f;
        st.z.rows_mut(2, n).copy_from(&z_rel);
        let w_new = st.w(self);
        self.finish(st, u, h, &w_old, &w_new, &fd, events);
    }

    /// Bookkeeping shared by both methods: energy flows, deflections, contact events.
    #[allow(clippy::too_many_arguments)] // the pieces of one step
    fn finish(
        &self,
        st: &mut GearboxState,
        u: &GearboxInputs,
        h: f64,
        w_old: &DVector<f64>,
        w_new: &DVector<f64>,
        fd: &DVector<f64>,
        events: &mut Vec<Event>,
    ) {
        let w_avg = 0.5 * (w_old + w_new);
        let s = self.s();
        st.ledger.input_j += h * (u.c_p_nm * w_avg[P] - u.c_s_nm * w_avg[s]);
        st.ledger.viscous_j += h
            * (0..w_avg.len())
                .map(|k| self.b[k] * w_old[k] * w_avg[k])
                .sum::<f64>();
        let thd_avg = &self.g * &w_avg;
        st.ledger.mesh_damping_j += h * fd.dot(&thd_avg);
        let thd = &self.g * w_new;
        for i in 0..self.n {
            let before = contact_of(self, i, st.theta[i]);
            st.theta[i] += h * thd[i];
            let after = contact_of(self, i, st.theta[i]);
            if before != after {
                events.push(Event::ContactChanged {
                    gear: i,
                    contact: after,
                });
            }
        }
        st.t_s += h;
        if !w_new
            .iter()
            .chain(st.theta.iter())
            .all(|x| x.is_finite() && x.abs() < 1e6)
        {
            events.push(Event::Diverged {
                what: format!(
                    "gearbox state left the physical range at t = {:.6} s",
                    st.t_s
                ),
            });
        }
    }

    /// The naive reference: hard `sgn` friction in w coordinates, explicit
    /// (semi-implicit Euler) fixed step. For comparison only.
    pub fn step_naive(
        &self,
        st: &mut GearboxState,
        u: &GearboxInputs,
        h: f64,
        events: &mut Vec<Event>,
    ) {
        let w_old = st.w(self);
        let (c, fd) = torques(self, &w_old, &st.theta, u);
        let v = &self.d * &w_old;
        let f = DVector::from_fn(self.n, |i, _| {
            u.capacity_nm[i] * v[i].signum() * f64::from(u8::from(v[i] != 0.0))
        });
        let acc = (c - self.d.transpose() * &f).component_div(&self.j);
        let w_new = &w_old + h * acc;
        let v_new = &self.d * &w_new;
        st.ledger.friction_j += h * f.dot(&(0.5 * (&v + &v_new)));
        st.sync_torque_nm = f;
        st.z = &self.t_inv * &w_new;
        for i in 0..self.n {
            st.stuck[i] = false;
        }
        self.finish(st, u, h, &w_old, &w_new, &fd, events);
    }

    /// Advances `dt` seconds in steps of at most `max_step_s`.
    pub fn advance(
        &self,
        st: &mut GearboxState,
        u: &GearboxInputs,
        dt: f64,
        max_step_s: f64,
        events: &mut Vec<Event>,
    ) {
        let steps = (dt / max_step_s).ceil().max(1.0) as usize;
        let h = dt / steps as f64;
        for _ in 0..steps {
            self.step(st, u, h, events);
        }
    }
}
