//! The exact integrator of the gearbox alone (the paper's equation (1), the
//! rig of `simulate --scenario`): between events the gearbox is linear, so a
//! piece of `h` seconds is one product `x' = e^{A h} x + Psi(h) B f` of the
//! configuration in force: each mesh on its flank or in its gap, each
//! synchronizer stuck or slipping one way. A piece in which anything changes
//! (a mesh reaching or leaving a flank, a slip reaching zero, a stuck
//! synchronizer's torque exceeding its capacity), or which starts where the
//! stick/slip decision is open, is redone with the fine method
//! ([`Gearbox::step`]), which finds and records the event.
//!
//! State `x = [z (n+2), theta (n)]`, forcing `f = [C_p, C_s, 1, F_1..F_n]`
//! (the constant column carries the backlash offsets of the meshes in
//! contact; `F_i` the friction torque of a slipping synchronizer, `K_i
//! sgn(z_i)`). A stuck synchronizer's slip row is pinned at 0, and the free
//! slips move as `z_N' = J_T2[N,N]^-1 (c_N - F_N)` (model-notes.md: the
//! constraint torque `F_S = c_S - J_T2[S,N] z_N'` is then what it carries).
//! Each piece is checked at `SUB` equal steps (a change of side, of slip
//! direction, or a stuck torque past its capacity at any of them sends it to
//! the fine method), and the energy ledger integrates its flows on the same
//! points of the exact trajectory (composite Simpson). All of it is one
//! product per piece with a matrix stacked once per configuration.
//!
//! Pure: no clock, no I/O. Matrices are built once per configuration met.

#![allow(
    clippy::many_single_char_names,
    clippy::similar_names,
    clippy::float_cmp,
    clippy::needless_range_loop
)]

use std::collections::HashMap;

use nalgebra::{DMatrix, DVector};

use super::system::{MAX_EXACT_GEARS, expm_chain};
use crate::model::gearbox::{Contact, contact_of};
use crate::model::{Event, Gearbox, GearboxInputs, GearboxState};

/// Columns of the forcing vector.
const F_CP: usize = 0;
const F_CS: usize = 1;
const F_ONE: usize = 2;
const F_SYNC: usize = 3;

/// A piece is checked at `SUB` equal steps (its end the last) for a change:
/// of a mesh's side, of a slip's direction, or of a stuck synchronizer's
/// torque beyond its capacity (the mesh torques oscillate: a peak inside the
/// piece must not pass unseen). The energy flows are integrated on the same
/// points by the composite Simpson rule.
const SUB: usize = 8;
const SIMPSON: [f64; SUB + 1] = [1.0, 4.0, 2.0, 4.0, 2.0, 4.0, 2.0, 4.0, 1.0];
const SIMPSON_SUM: f64 = 24.0;

/// What the integrator did.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct RigStats {
    /// Pieces advanced by one exact product.
    pub exact_pieces: u64,
    /// Pieces redone with the fine method (an event, or an open decision).
    pub fine_pieces: u64,
    /// Configurations whose matrices were built.
    pub configs_built: u64,
}

/// One configuration's matrices for a piece of the integrator's length.
struct Piece {
    /// The continuous system `x' = A x + B f`.
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    /// The stuck synchronizers.
    s_set: Vec<usize>,
    /// Everything a piece needs from `[x; f]`, in one product: at each point
    /// `t = k h / SUB`, `k = 0..=SUB`, the state (`[e^{A t} | Psi(t) B]`),
    /// the stuck synchronizers' torques, the speeds `w = T z` and the mesh
    /// rates `G w` of the energy flows. `None` until an exact piece is tried
    /// in the configuration (the half-step shifts need only `A` and `B`).
    stack: Option<DMatrix<f64>>,
}

/// The exact integrator of one gearbox, with its matrix cache.
pub struct GearboxExact {
    piece_s: f64,
    fine_steps: usize,
    fine_s: f64,
    cache: HashMap<u64, Piece>,
    pub stats: RigStats,
    /// `[x; f]` and the stacked product's result (buffers).
    xf: DVector<f64>,
    res: DVector<f64>,
}

fn side(c: Contact) -> f64 {
    match c {
        Contact::Drive => 1.0,
        Contact::Coast => -1.0,
        Contact::Gap => 0.0,
    }
}

impl GearboxExact {
    /// Pieces of `fine_steps` fine steps of `fine_s` seconds each.
    #[must_use]
    pub fn new(fine_s: f64, fine_steps: usize) -> Self {
        let fine_steps = fine_steps.max(1);
        Self {
            piece_s: fine_s * fine_steps as f64,
            fine_steps,
            fine_s,
            cache: HashMap::new(),
            stats: RigStats::default(),
            xf: DVector::zeros(0),
            res: DVector::zeros(0),
        }
    }

    /// Advances one piece from `st.t_s`. `fill(t, u)` writes the inputs at
    /// time `t` into `u`: the exact piece holds them at its middle, the fine
    /// method at the middle of each of its steps (a linear ramp then
    /// delivers its exact impulse, without the lag of inputs sampled at the
    /// start). `smooth`: the inputs are linear over the piece (no
    /// breakpoint of their profiles inside it); if not, the fine method
    /// takes the piece.
    pub fn step(
        &mut self,
        gb: &Gearbox,
        st: &mut GearboxState,
        u: &mut GearboxInputs,
        fill: &dyn Fn(f64, &mut GearboxInputs),
        smooth: bool,
        events: &mut Vec<Event>,
    ) {
        let t0 = st.t_s;
        fill(t0 + 0.5 * self.piece_s, u);
        if !(smooth && self.try_exact(gb, st, u)) {
            self.stats.fine_pieces += 1;
            // The fine method is a leapfrog whose speeds lag its deflections
            // by half a step: shifted in on the way in and out on the way
            // out, so that the exact pieces on either side see speeds and
            // deflections of the same instant.
            fill(t0 + 0.5 * self.fine_s, u);
            self.half_kick(gb, st, u, -1.0);
            for k in 0..self.fine_steps {
                fill(t0 + (k as f64 + 0.5) * self.fine_s, u);
                gb.step(st, u, self.fine_s, events);
            }
            self.half_kick(gb, st, u, 1.0);
        }
    }

    /// `z += sign h/2 z'` in the configuration in force (none past
    /// `MAX_EXACT_GEARS`).
    fn half_kick(&mut self, gb: &Gearbox, st: &mut GearboxState, u: &GearboxInputs, sign: f64) {
        let n = gb.n;
        let m = n + 2;
        let Some((key, sides)) = config_of(gb, st) else {
            return;
        };
        self.piece(gb, key, &sides, &st.stuck, false);
        let piece = &self.cache[&key];
        write_state_and_forcing(st, u, &mut self.xf);
        let dim = m + n;
        let (x, f) = self.xf.as_slice().split_at(dim);
        let z: Vec<f64> = (0..m)
            .map(|k| {
                let dx: f64 = (0..dim).map(|c| piece.a[(k, c)] * x[c]).sum::<f64>()
                    + (0..f.len()).map(|c| piece.b[(k, c)] * f[c]).sum::<f64>();
                x[k] + sign * 0.5 * self.fine_s * dx
            })
            .collect();
        st.set_z(gb, &z);
    }

    /// The matrices of a configuration, built when first met; with `full`,
    /// its stacked piece matrix too (the matrix exponentials: counted in
    /// `configs_built`).
    fn piece(&mut self, gb: &Gearbox, key: u64, sides: &[f64], stuck: &[bool], full: bool) {
        let have = self.cache.get(&key).map(|p| p.stack.is_some());
        if have.is_none() || (full && have == Some(false)) {
            let p = build(gb, sides, stuck, self.piece_s, full);
            self.stats.configs_built += u64::from(full);
            self.cache.insert(key, p);
        }
    }

    /// The exact piece, if nothing happens in it; `false` leaves `st` as it was.
    fn try_exact(&mut self, gb: &Gearbox, st: &mut GearboxState, u: &GearboxInputs) -> bool {
        let n = gb.n;
        let m = n + 2;
        let dim = m + n;
        {
            let slips = &st.z().as_slice()[2..];
            // A slipping synchronizer at exactly zero slip with capacity: the
            // stick/slip decision is open (the fine method takes it).
            if (0..n).any(|i| !st.stuck[i] && slips[i] == 0.0 && u.capacity_nm[i] > 0.0) {
                return false;
            }
        }
        let Some((key, sides)) = config_of(gb, st) else {
            return false;
        };
        self.piece(gb, key, &sides, &st.stuck, true);
        let piece = &self.cache[&key];
        let Some(stack) = piece.stack.as_ref() else {
            return false;
        };
        write_state_and_forcing(st, u, &mut self.xf);
        let xf = &self.xf;
        let f = &xf.as_slice()[dim..];
        let ns = piece.s_set.len();
        if self.res.len() != stack.nrows() {
            self.res = DVector::zeros(stack.nrows());
        }
        // Every point of the piece in one product.
        self.res.gemv(1.0, stack, xf, 0.0);
        let res = self.res.as_slice();
        let z0 = &xf.as_slice()[..m];
        let carries = |fs: &[f64]| {
            piece
                .s_set
                .iter()
                .zip(fs)
                .all(|(&i, v)| v.abs() <= u.capacity_nm[i])
        };
        // Same side of every backlash and same slip direction at a state,
        // and every stuck synchronizer carrying its torque.
        let holds = |y: &[f64], fs: &[f64]| {
            (0..n).all(|i| {
                side(contact_of(gb, i, y[m + i])) == sides[i]
                    && (st.stuck[i]
                        || u.capacity_nm[i] <= 0.0
                        || y[2 + i].signum() == z0[2 + i].signum() && y[2 + i] != 0.0)
            }) && y.iter().all(|v| v.abs() < 1e6)
                && carries(fs)
        };
        let block = dim + ns + m + n;
        let point = |k: usize| res[k * block..(k + 1) * block].split_at(dim);
        // The start (its stuck torques), then every later point.
        if !carries(&point(0).1[..ns]) {
            return false;
        }
        if !(1..=SUB).all(|k| {
            let (y, rest) = point(k);
            holds(y, &rest[..ns])
        }) {
            return false;
        }
        let flows = simpson_flows(gb, &point, (f, &sides, &st.stuck), ns);
        // Accepted: the state, the ledger, the synchronizer torques.
        let end = SUB * block;
        let mut z_new = [0.0; MAX_EXACT_GEARS + 2];
        z_new[..m].copy_from_slice(&res[end..end + m]);
        for i in 0..n {
            if st.stuck[i] {
                z_new[2 + i] = 0.0;
            }
        }
        st.set_z(gb, &z_new[..m]);
        st.theta.copy_from_slice(&res[end + m..end + dim]);
        if st.track_energy {
            let h = self.piece_s;
            let l = &mut st.ledger;
            l.input_j += h * flows[0];
            l.viscous_j += h * flows[1];
            l.mesh_damping_j += h * flows[2];
            l.friction_j += h * flows[3];
        }
        for i in 0..n {
            st.sync_torque_nm[i] = f[F_SYNC + i];
        }
        for (&i, v) in piece.s_set.iter().zip(&res[end + dim..end + dim + ns]) {
            st.sync_torque_nm[i] = *v;
        }
        st.t_s += self.piece_s;
        self.stats.exact_pieces += 1;
        true
    }
}

/// The energy flows over a piece (input, viscous, mesh damping, friction;
/// W, averaged), by composite Simpson on its points: `point(k)` is the
/// state and the rest of the stacked rows at point `k`.
fn simpson_flows<'a>(
    gb: &Gearbox,
    point: &dyn Fn(usize) -> (&'a [f64], &'a [f64]),
    (f, sides, stuck): (&[f64], &[f64], &[bool]),
    ns: usize,
) -> [f64; 4] {
    let n = gb.n;
    let m = n + 2;
    let s_idx = gb.s();
    let mut flows = [0.0; 4];
    for k in 0..=SUB {
        let (y, rest) = point(k);
        let (w, thd) = rest[ns..].split_at(m);
        let weight = SIMPSON[k] / SIMPSON_SUM;
        let q = [
            f[F_CP] * w[0] - f[F_CS] * w[s_idx],
            (0..m).map(|j| gb.b[j] * w[j] * w[j]).sum(),
            (0..n)
                .filter(|&i| sides[i] != 0.0)
                .map(|i| gb.params.gears[i].mesh_damping_nm_s_rad * thd[i] * thd[i])
                .sum(),
            (0..n)
                .filter(|&i| !stuck[i])
                .map(|i| f[F_SYNC + i] * y[2 + i])
                .sum(),
        ];
        for (a, b) in flows.iter_mut().zip(q) {
            *a += weight * b;
        }
    }
    flows
}

/// The configuration's key and the side of each mesh (`None` past
/// `MAX_EXACT_GEARS` gears).
fn config_of(gb: &Gearbox, st: &GearboxState) -> Option<(u64, Vec<f64>)> {
    let n = gb.n;
    if n > MAX_EXACT_GEARS {
        return None;
    }
    let mut key = 0u64;
    let mut sides = vec![0.0; n];
    for i in 0..n {
        let c = contact_of(gb, i, st.theta[i]);
        sides[i] = side(c);
        let code = match c {
            Contact::Gap => 0u64,
            Contact::Drive => 1,
            Contact::Coast => 2,
        };
        key |= code << (2 * i);
        if st.stuck[i] {
            key |= 1 << (32 + i);
        }
    }
    Some((key, sides))
}

/// `[x; f]` into `xf`: `x = [z, theta]`, `f = [C_p, C_s, 1, F]` (slipping
/// synchronizers at `K_i sgn(z_i)`, 0 at exactly zero slip).
fn write_state_and_forcing(st: &GearboxState, u: &GearboxInputs, xf: &mut DVector<f64>) {
    let n = st.theta.len();
    let m = n + 2;
    let dim = m + n;
    if xf.len() != dim + F_SYNC + n {
        *xf = DVector::zeros(dim + F_SYNC + n);
    }
    let z = st.z();
    let v = xf.as_mut_slice();
    v[..m].copy_from_slice(z.as_slice());
    v[m..dim].copy_from_slice(st.theta.as_slice());
    let f = &mut v[dim..];
    f.fill(0.0);
    f[F_CP] = u.c_p_nm;
    f[F_CS] = u.c_s_nm;
    f[F_ONE] = 1.0;
    for i in 0..n {
        let s = z[2 + i];
        if !st.stuck[i] && s != 0.0 {
            f[F_SYNC + i] = u.capacity_nm[i] * s.signum();
        }
    }
}

/// The matrices of one configuration (`sides`: the flank of each mesh, 0
/// in the gap; `stuck`: the stuck synchronizers) for pieces of `h` s.
/// (`full`: with the stacked matrix of a piece; without, only `A` and `B`.)
fn build(gb: &Gearbox, sides: &[f64], stuck: &[bool], h: f64, full: bool) -> Piece {
    let n = gb.n;
    let m = n + 2;
    let dim = m + n;
    let nf = F_SYNC + n;
    let t = &gb.t;
    let tt = t.transpose();
    // Generalized torque in w: C = -B w - G^T f_mesh + e_p C_p - e_s C_s,
    // f_mesh = k (theta - side g) + d G w on the meshes in contact.
    let mut kc = DVector::zeros(n);
    let mut dc = DVector::zeros(n);
    let mut offset = DVector::zeros(n);
    for i in 0..n {
        if sides[i] != 0.0 {
            let g = &gb.params.gears[i];
            kc[i] = g.stiffness_nm_rad;
            dc[i] = g.mesh_damping_nm_s_rad;
            offset[i] = g.stiffness_nm_rad * sides[i] * gb.backlash_rad(i);
        }
    }
    let gt = gb.g.transpose();
    let c_w = -DMatrix::from_diagonal(&gb.b) - &gt * DMatrix::from_diagonal(&dc) * &gb.g;
    // c = T^T C, in (z, theta, f).
    let czz = &tt * c_w * t;
    let czth = -(&tt * &gt * DMatrix::from_diagonal(&kc));
    let mut czf = DMatrix::zeros(m, nf);
    let s = gb.s();
    for r in 0..m {
        czf[(r, F_CP)] = tt[(r, 0)];
        czf[(r, F_CS)] = -tt[(r, s)];
    }
    czf.set_column(F_ONE, &(&tt * &gt * &offset));
    for i in 0..n {
        czf[(2 + i, F_SYNC + i)] = -1.0; // T^T D^T F = [0; F]
    }
    // z' = W c with W = diag(1/Delta1, 1/Delta2, J_T2[N,N]^-1 on the free slips).
    let free: Vec<usize> = (0..n).filter(|&i| !stuck[i]).collect();
    let s_set: Vec<usize> = (0..n).filter(|&i| stuck[i]).collect();
    let jt2 = gb.j_t.view((2, 2), (n, n)).clone_owned();
    let sub = |rows: &[usize], cols: &[usize]| {
        DMatrix::from_fn(rows.len(), cols.len(), |r, c| jt2[(rows[r], cols[c])])
    };
    let jnn_inv = sub(&free, &free)
        .try_inverse()
        .unwrap_or_else(|| DMatrix::zeros(free.len(), free.len()));
    let mut wm = DMatrix::zeros(m, m);
    wm[(0, 0)] = 1.0 / gb.delta1;
    wm[(1, 1)] = 1.0 / gb.delta2;
    for (a, &i) in free.iter().enumerate() {
        for (b, &j) in free.iter().enumerate() {
            wm[(2 + i, 2 + j)] = jnn_inv[(a, b)];
        }
    }
    let mut a = DMatrix::zeros(dim, dim);
    a.view_mut((0, 0), (m, m)).copy_from(&(&wm * &czz));
    a.view_mut((0, m), (m, n)).copy_from(&(&wm * &czth));
    a.view_mut((m, 0), (n, m)).copy_from(&(&gb.g * t));
    let mut b = DMatrix::zeros(dim, nf);
    b.view_mut((0, 0), (m, nf)).copy_from(&(&wm * &czf));
    if !full {
        return Piece {
            a,
            b,
            s_set,
            stack: None,
        };
    }
    let out = stuck_output(gb, (&czz, &czth, &czf), &jt2, (&s_set, &free), &jnn_inv);
    let stack = stack_of(gb, (&a, &b), &s_set, &out, h);
    Piece {
        a,
        b,
        s_set,
        stack: Some(stack),
    }
}

/// The stacked matrix of a piece of `h` s (see [`Piece::stack`]) from the
/// configuration's `A`, `B`, stuck set and stuck-torque rows `out`.
fn stack_of(
    gb: &Gearbox,
    (a, b): (&DMatrix<f64>, &DMatrix<f64>),
    s_set: &[usize],
    out: &DMatrix<f64>,
    h: f64,
) -> DMatrix<f64> {
    let n = gb.n;
    let m = n + 2;
    let dim = m + n;
    let nf = F_SYNC + n;
    let t = &gb.t;
    let pin = |phi: &mut DMatrix<f64>, psib: &mut DMatrix<f64>| {
        for &i in s_set {
            phi.row_mut(2 + i).fill(0.0);
            psib.row_mut(2 + i).fill(0.0);
        }
    };
    // [e^{A t} | Psi(t) B] at t = k h / SUB, k = 0..=SUB, from the one at
    // h / SUB: Phi_{k+1} = Phi_k Phi_1, Psi_{k+1} B = Psi_k B + Phi_k Psi_1 B.
    let (phi1, psib1) = expm_chain(a, b, h / SUB as f64, 1)
        .pop()
        .expect("one length");
    let mut grid = Vec::with_capacity(SUB + 1);
    let (mut phi, mut psib) = (DMatrix::identity(dim, dim), DMatrix::zeros(dim, nf));
    for _ in 0..=SUB {
        let (mut p, mut q) = (phi.clone(), psib.clone());
        pin(&mut p, &mut q);
        let mut pq = DMatrix::zeros(dim, dim + nf);
        pq.view_mut((0, 0), (dim, dim)).copy_from(&p);
        pq.view_mut((0, dim), (dim, nf)).copy_from(&q);
        grid.push(pq);
        psib += &phi * &psib1;
        phi = &phi * &phi1;
    }
    let ns = s_set.len();
    let block = dim + ns + m + n;
    let mut stack = DMatrix::zeros((SUB + 1) * block, dim + nf);
    for (k, pq) in grid.iter().enumerate() {
        // F_S(y) = out [y; f] = out_x (P [x; f]) + [0 | out_f] [x; f].
        let mut fs = out.columns(0, dim) * pq;
        let mut tail = fs.columns_mut(dim, nf);
        tail += out.columns(dim, nf);
        let w = t * pq.rows(0, m);
        let thd = &gb.g * &w;
        let r = k * block;
        stack.view_mut((r, 0), (dim, dim + nf)).copy_from(pq);
        stack.view_mut((r + dim, 0), (ns, dim + nf)).copy_from(&fs);
        stack
            .view_mut((r + dim + ns, 0), (m, dim + nf))
            .copy_from(&w);
        stack
            .view_mut((r + dim + ns + m, 0), (n, dim + nf))
            .copy_from(&thd);
    }
    stack
}

/// The torques of the stuck synchronizers as `F_S = out [x; f]`:
/// `F_S = c_S - J_T2[S,N] z_N'`, `z_N' = J_T2[N,N]^-1 (c_N - F_N)`, from the
/// generalized torque `c = (czz, czth, czf) [z, theta, f]` without friction.
fn stuck_output(
    gb: &Gearbox,
    (czz, czth, czf): (&DMatrix<f64>, &DMatrix<f64>, &DMatrix<f64>),
    jt2: &DMatrix<f64>,
    (s_set, free): (&[usize], &[usize]),
    jnn_inv: &DMatrix<f64>,
) -> DMatrix<f64> {
    let n = gb.n;
    let m = n + 2;
    let dim = m + n;
    let nf = F_SYNC + n;
    let mut out = DMatrix::zeros(s_set.len(), dim + nf);
    if s_set.is_empty() {
        return out;
    }
    let mut c_all = DMatrix::zeros(n, dim + nf);
    for i in 0..n {
        for k in 0..m {
            c_all[(i, k)] = czz[(2 + i, k)];
        }
        for k in 0..n {
            c_all[(i, m + k)] = czth[(2 + i, k)];
        }
        // The friction columns stay 0: c here is without friction.
        for k in 0..F_SYNC {
            c_all[(i, dim + k)] = czf[(2 + i, k)];
        }
    }
    let jsn = DMatrix::from_fn(s_set.len(), free.len(), |r, c| jt2[(s_set[r], free[c])]);
    let jsn_jnn = jsn * jnn_inv;
    for (r, &i) in s_set.iter().enumerate() {
        let mut row = c_all.row(i).clone_owned();
        for (a, &j) in free.iter().enumerate() {
            let k = jsn_jnn[(r, a)];
            row -= c_all.row(j) * k;
            row[dim + F_SYNC + j] += k; // - J_SN J_NN^-1 (-F_N)
        }
        out.set_row(r, &row);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::GearboxParams;

    /// The default box with a vehicle's 5 kg m^2 at the secondary.
    fn rig_gearbox() -> Gearbox {
        let mut p = GearboxParams::default();
        p.secondary_inertia_kg_m2 += 5.0;
        Gearbox::new(&p).expect("valid")
    }

    fn inputs(gb: &Gearbox, c_p: f64, caps: &[(usize, f64)]) -> GearboxInputs {
        let mut capacity_nm = vec![gb.params.sync_drag_nm; gb.n];
        for &(i, c) in caps {
            capacity_nm[i] = c;
        }
        GearboxInputs {
            c_p_nm: c_p,
            c_s_nm: 0.0,
            capacity_nm,
        }
    }

    /// 1st locked, on the drive flank, torque held: exact pieces and the
    /// fine method agree, and the exact pieces were used.
    #[test]
    fn a_locked_gear_matches_the_fine_method() {
        let gb = rig_gearbox();
        let r = gb.rigid_mode(0) * 50.0;
        let mut theta = DVector::zeros(gb.n);
        theta[0] = 0.0012;
        let u = inputs(&gb, 100.0, &[(0, 20_000.0)]);
        let mut a = GearboxState::new(&gb, &r, &theta);
        let mut b = a.clone();
        let h = gb.resolving_step(1e-5);
        let mut ex = GearboxExact::new(h, 16);
        let mut ev = Vec::new();
        let mut ua = u.clone();
        for _ in 0..200 {
            ex.step(&gb, &mut a, &mut ua, &|_, _| {}, true, &mut ev);
            for _ in 0..16 {
                gb.step(&mut b, &u, h, &mut ev);
            }
        }
        assert!(
            ex.stats.exact_pieces > ex.stats.fine_pieces,
            "{:?}",
            ex.stats
        );
        let (wa, wb) = (a.w(&gb), b.w(&gb));
        // The shafts follow the fine method; the idle wheels rattle in their
        // backlash under the drag, which the two methods time differently.
        for k in [0, gb.s()] {
            assert!(
                (wa[k] - wb[k]).abs() < 1e-3 * wb[k].abs(),
                "w[{k}]: {} vs {}",
                wa[k],
                wb[k]
            );
        }
        assert!(a.stuck[0] && a.slips()[0] == 0.0);
        // The stuck synchronizer carries the torque of the locked gear.
        assert!(a.sync_torque_nm[0].abs() > 50.0, "{}", a.sync_torque_nm[0]);
    }

    /// A synchronizing cone: the exact pieces hand the lock to the fine
    /// method, which records it once.
    #[test]
    fn a_synchronization_is_found_and_recorded() {
        let gb = rig_gearbox();
        let mut w = gb.rigid_mode(0) * 100.0;
        w[0] = 300.0; // primary above 2nd's speed: 2nd's cone slows it
        let theta = DVector::zeros(gb.n);
        let mut st = GearboxState::new(&gb, &w, &theta);
        let mut u = inputs(&gb, 0.0, &[(1, 40.0)]);
        let h = gb.resolving_step(1e-5);
        let mut ex = GearboxExact::new(h, 16);
        let mut ev = Vec::new();
        while st.t_s < 0.2 {
            ex.step(&gb, &mut st, &mut u, &|_, _| {}, true, &mut ev);
        }
        let locks = ev
            .iter()
            .filter(|e| matches!(e, Event::SyncLocked { gear: 1 }))
            .count();
        assert!(locks >= 1 && st.stuck[1], "{ev:?}");
        assert!(
            ex.stats.exact_pieces > ex.stats.fine_pieces,
            "{:?}",
            ex.stats
        );
    }

    /// One exact piece (meshes in contact, 1st locked, the others slipping)
    /// against the fine method at 1e-10 s steps: they agree to the fine
    /// method's own first-order error.
    #[test]
    fn one_piece_matches_micro_steps() {
        let gb = rig_gearbox();
        let mut w = gb.rigid_mode(0) * 100.0;
        w[0] += 0.5;
        w[3] += 5.0;
        let mut theta = DVector::zeros(gb.n);
        for i in 0..gb.n {
            theta[i] = if i % 2 == 0 { 0.003 } else { -0.0035 };
        }
        let mut caps = vec![0.4; gb.n];
        caps[0] = 20_000.0;
        caps[1] = 40.0;
        let u = GearboxInputs {
            c_p_nm: 30.0,
            c_s_nm: 5.0,
            capacity_nm: caps,
        };
        let st0 = GearboxState::new(&gb, &w, &theta);
        let mut a = st0.clone();
        let mut ex = GearboxExact::new(1e-5, 2);
        let mut ua = u.clone();
        let mut ev = Vec::new();
        ex.step(&gb, &mut a, &mut ua, &|_, _| {}, true, &mut ev);
        assert_eq!(ex.stats.exact_pieces, 1, "{ev:?}");
        let mut b = st0.clone();
        for _ in 0..200_000 {
            gb.step(&mut b, &u, 1e-10, &mut ev);
        }
        assert!(ev.is_empty(), "{ev:?}");
        let (wa, wb) = (a.w(&gb), b.w(&gb));
        for k in 0..wa.len() {
            assert!(
                (wa[k] - wb[k]).abs() < 2e-6,
                "w[{k}]: {} vs {}",
                wa[k],
                wb[k]
            );
        }
        for k in 0..gb.n {
            assert!((a.theta[k] - b.theta[k]).abs() < 2e-9, "theta[{k}]");
        }
    }
}
