//! One configuration's linear system, as the exact integrator sees it:
//! the layout of the state vector `x` and the forcing `f`, the
//! configuration key, the fused matrices of a piece (`Level`, with the
//! energy ledger's `Nodes`), the matrix exponentials, pinning of stuck
//! coordinates, the energy flows, and the inputs a control period holds.
//! Pure: no clock, no I/O.

#![allow(
    clippy::many_single_char_names,
    clippy::similar_names,
    clippy::float_cmp,
    clippy::needless_range_loop
)]

use nalgebra::DMatrix;

use crate::model::driveline::{Driveline, DrivelineInputs, DrivelineState};
use crate::model::gearbox::Contact;
use crate::model::kernel::{Padded, Pool, gemv_padded, padded};

/// The solver's resolved step sizes (from `SolverParams` and the layout).
#[derive(Copy, Clone, Debug, PartialEq)]
pub(crate) struct Steps {
    /// Piece of the exact method, s (a whole number of them per 1 ms).
    pub(crate) exact_s: f64,
    /// Largest step of the fine method, s.
    pub(crate) fine_s: f64,
    /// Whole quiet periods where the bound allows.
    pub(crate) quiet: bool,
}

/// Short pieces per quiet piece (one 1 ms control period at the default
/// `event_step_rad`).
pub(crate) const QUIET_PIECES: usize = 6;

/// Layouts up to this many gears are integrated exactly (the configuration
/// key packs two bits of contact and one stuck bit per gear); larger ones use
/// the fine method throughout.
pub const MAX_EXACT_GEARS: usize = 16;

/// Columns of the forcing vector `f`.
pub(crate) const F_ONE: usize = 0; // constant terms (engine friction at rest)
pub(crate) const F_COMBUSTION: usize = 1;
pub(crate) const F_CLUTCH: usize = 2; // slipping clutch torque, engine to disc, signed
pub(crate) const F_WHEEL: usize = 3; // rolling resistance and brakes, signed against motion
pub(crate) const F_GRADE: usize = 4;
pub(crate) const F_AERO: usize = 5;
pub(crate) const F_SYNC: usize = 6; // + gear: slipping synchronizer torque, signed
// Then, at `Layout::flank(gear)`: the flank a mesh in contact is on (drive 1,
// coast -1, 0 in the gap), so that both flanks share one linear system.

/// 3-point Gauss-Legendre nodes on [0, 1] and their weights.
pub(crate) const GL_NODES: [f64; 3] = [0.112_701_665_379_258_3, 0.5, 0.887_298_334_620_741_7];
pub(crate) const GL_WEIGHTS: [f64; 3] = [5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0];

/// Indices into the state vector.
#[derive(Copy, Clone, Debug)]
pub(crate) struct Layout {
    pub(crate) n: usize,
}

impl Layout {
    pub(crate) fn th(self, i: usize) -> usize {
        self.n + 2 + i
    }
    pub(crate) fn we(self) -> usize {
        2 * self.n + 2
    }
    pub(crate) fn wc(self) -> usize {
        2 * self.n + 3
    }
    pub(crate) fn thd(self) -> usize {
        2 * self.n + 4
    }
    pub(crate) fn tha(self) -> usize {
        2 * self.n + 5
    }
    pub(crate) fn wv(self) -> usize {
        2 * self.n + 6
    }
    pub(crate) fn dim(self) -> usize {
        2 * self.n + 7
    }
    pub(crate) fn nf(self) -> usize {
        F_SYNC + 2 * self.n
    }
    pub(crate) fn flank(self, i: usize) -> usize {
        F_SYNC + self.n + i
    }
    /// Event outputs: stuck synchronizer torques (n), clutch torque while
    /// stuck, wheel drive torque, torque on the crank while held.
    pub(crate) fn ne(self) -> usize {
        self.n + 3
    }
}

/// Which linear system applies.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub(crate) struct Config {
    /// Per gear (the first `n` entries).
    pub(crate) contact: [Contact; MAX_EXACT_GEARS],
    pub(crate) stuck: u64,
    pub(crate) clutch_stuck: bool,
    pub(crate) wheel_stuck: bool,
    /// Crank turning forwards (1), backwards (-1) or held at rest (0).
    pub(crate) engine: i8,
}

impl Config {
    /// The configuration whose linear system applies: the drive and the
    /// coast flank of a mesh differ only in the sign of the backlash offset,
    /// which is forcing (`Layout::flank`), so both map to `Drive`.
    pub(crate) fn shape(&self) -> Config {
        let mut s = *self;
        for c in &mut s.contact {
            if *c == Contact::Coast {
                *c = Contact::Drive;
            }
        }
        s
    }

    pub(crate) fn key(&self, ledger: bool) -> u64 {
        let mut k = 0u64;
        for (i, c) in self.contact.iter().enumerate() {
            let v = match c {
                Contact::Gap => 0u64,
                Contact::Drive => 1,
                Contact::Coast => 2,
            };
            k |= v << (2 * i);
        }
        k |= (self.stuck & 0xffff) << 32;
        k |= u64::from(self.clutch_stuck) << 48;
        k |= u64::from(self.wheel_stuck) << 49;
        k |= u64::from(self.engine.unsigned_abs()) << 50;
        k |= u64::from(self.engine < 0) << 51;
        k |= u64::from(ledger) << 52;
        k
    }

    /// The configuration and ledger flag of a [`Config::key`] of a
    /// driveline with `n` gears; `None` for a key no such configuration has
    /// (read from a file: contacts or stuck synchronizers beyond `n`,
    /// unknown bits).
    pub(crate) fn from_key(k: u64, n: usize) -> Option<(Config, bool)> {
        let stuck = (k >> 32) & 0xffff;
        if n > MAX_EXACT_GEARS || k >> 53 != 0 || stuck >> n != 0 {
            return None;
        }
        let mut contact = [Contact::Gap; MAX_EXACT_GEARS];
        for (i, c) in contact.iter_mut().enumerate() {
            *c = match (k >> (2 * i)) & 3 {
                0 => Contact::Gap,
                1 if i < n => Contact::Drive,
                2 if i < n => Contact::Coast,
                _ => return None,
            };
        }
        let bit = |b: u32| (k >> b) & 1 == 1;
        let engine = match (bit(50), bit(51)) {
            (false, false) => 0,
            (true, false) => 1,
            (true, true) => -1,
            (false, true) => return None,
        };
        let cfg = Config {
            contact,
            stuck,
            clutch_stuck: bit(48),
            wheel_stuck: bit(49),
            engine,
        };
        Some((cfg, bit(52)))
    }

    /// The key of its mode: the stuck set, clutch, wheels and crank (the
    /// contacts, bits 0..32 of [`Config::key`], cleared).
    pub(crate) fn mode_key(&self) -> u64 {
        self.key(false) & !0xffff_ffff
    }
}

/// What an extra output row of a piece checks.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub(crate) enum Check {
    /// Torque of stuck synchronizer `i` against its capacity.
    Sync(usize),
    /// Torque through the stuck clutch against its capacity.
    Clutch,
    /// Drive torque on held wheels against the brakes and rolling resistance.
    Wheels,
    /// Torque on the held crank against its breakaway friction.
    Crank,
}

/// Pieces are `h / 2^level` long, `level < LEVELS`: a piece in which
/// something changes is split in two down to `h / 2^(LEVELS-1)`, and only
/// such a smallest piece is done with the fine method.
pub(crate) const LEVELS: usize = 4;

/// The fused matrices of one piece length, so that one product
/// `y = P x + q` gives the new state (rows `0..dim`), the mesh deflection
/// rates and accelerations at the end (`dim..dim+n`, `dim+n..dim+2n`) and
/// the constraint outputs of the checks (`dim+2n..`); `q = Q f` is formed
/// once per control period.
#[derive(Debug)]
pub(crate) struct Level {
    /// `P` (rows x dim) and `Q` (rows x nf), column-major with the rows
    /// padded to `stride` (a multiple of 8) for the product kernel.
    pub(crate) p: Vec<f64>,
    pub(crate) q: Vec<f64>,
    pub(crate) stride: usize,
    pub(crate) nodes: Nodes,
}

/// The energy ledger of a piece of length `h`: `e^{A c h}` and `Psi(c h) B`
/// at the 3-point Gauss-Legendre nodes `c`, pinned, rows padded to `stride`
/// (none without the ledger).
#[derive(Debug)]
pub(crate) struct Nodes {
    pub(crate) at: Vec<(Vec<f64>, Vec<f64>)>,
    pub(crate) stride: usize,
}

impl Nodes {
    pub(crate) fn new(
        sys_a: &DMatrix<f64>,
        sys_b: &DMatrix<f64>,
        l: Layout,
        cfg: &Config,
        h: f64,
        ledger: bool,
    ) -> Self {
        let stride = l.dim().div_ceil(8) * 8;
        let at = if ledger {
            GL_NODES
                .iter()
                .map(|&c| {
                    let (mut phi, mut psib) = expm_chain(sys_a, sys_b, c * h, 1)
                        .pop()
                        .expect("one length");
                    pin(l, cfg, &mut phi, &mut psib);
                    (padded(&phi, stride), padded(&psib, stride))
                })
                .collect()
        } else {
            Vec::new()
        };
        Self { at, stride }
    }

    /// Adds the energy flows of the piece from `x` under `f` to the ledgers
    /// (`zeros`, `c`, `xn`, `w`: buffers).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn integrate(
        &self,
        dl: &Driveline,
        cfg: &Config,
        st: &mut DrivelineState,
        h: f64,
        x: &[f64],
        (f, fr): (&[f64], &[f64]),
        (zeros, c, xn, w): (&[f64], &mut [f64], &mut [f64], &mut [f64]),
    ) {
        let mut q = Flows::default();
        for (k, (phi, psib)) in self.at.iter().enumerate() {
            gemv_padded(psib, self.stride, fr, zeros, c);
            gemv_padded(phi, self.stride, x, c, xn);
            q.add(&flows(dl, cfg, xn, f, w), GL_WEIGHTS[k]);
        }
        add_flows(st, &q, h);
    }
}

/// Parlett-Reinsch balancing with powers of two (exact in floating point):
/// returns `d` with `D^-1 A D` balanced, `D = diag(d)`.
pub(crate) fn balance(a: &DMatrix<f64>) -> Vec<f64> {
    let n = a.nrows();
    let mut m = a.clone();
    let mut d = vec![1.0; n];
    for _ in 0..100 {
        let mut converged = true;
        for i in 0..n {
            // Off-diagonal sums of column and row i, in index order (no
            // branch per entry): column i is contiguous, row i strided.
            let v = m.as_slice();
            let col = &v[i * n..(i + 1) * n];
            let c: f64 = col[..i].iter().chain(&col[i + 1..]).map(|x| x.abs()).sum();
            let r: f64 = (0..i).chain(i + 1..n).map(|j| v[i + j * n].abs()).sum();
            if c == 0.0 || r == 0.0 {
                continue;
            }
            let s = c + r;
            let mut f = 1.0;
            let mut cc = c;
            while cc < r / 2.0 {
                f *= 2.0;
                cc *= 4.0;
            }
            while cc >= r * 2.0 {
                f /= 2.0;
                cc /= 4.0;
            }
            if (cc + r) / f < 0.95 * s {
                converged = false;
                d[i] *= f;
                for j in 0..n {
                    m[(i, j)] /= f;
                    m[(j, i)] *= f;
                }
            }
        }
        if converged {
            break;
        }
    }
    d
}

/// `(e^{A t}, int_0^t e^{A s} ds)`: balancing, then a Taylor series of `Psi`
/// at `t / 2^k` with `|A t / 2^k| <= 1/2`, then `k` doublings
/// `Psi(2h) = Psi + Phi Psi`, `Phi(2h) = Phi^2`.
#[cfg(test)]
pub(crate) fn expm_pair(a: &DMatrix<f64>, t: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let eye = DMatrix::<f64>::identity(a.nrows(), a.nrows());
    expm_chain(a, &eye, t, 1).pop().expect("one length")
}

/// `(e^{A s}, Psi(s) B)` at `s = t / 2^(m-1), ..., t / 2, t` (shortest
/// first), from one chain of doublings that carries `Psi B` (narrower than
/// `Psi` when `B` has fewer columns than `A`).
pub(crate) fn expm_chain(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    t: f64,
    m: usize,
) -> Vec<(DMatrix<f64>, DMatrix<f64>)> {
    expm_chain_padded(a, b, t, m, &mut Pool::default())
        .into_iter()
        .map(|(phi, psib)| (phi.to_dmatrix(), psib.to_dmatrix()))
        .collect()
}

/// [`expm_chain`] in the padded form of the product kernel (what a build
/// keeps: no conversion on the way).
pub(crate) fn expm_chain_padded(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    t: f64,
    m: usize,
    pool: &mut Pool,
) -> Vec<(Padded, Padded)> {
    let n = a.nrows();
    let d = balance(a);
    let mut x = pool.filled(n, n, |i, j| a[(i, j)] * d[j] / d[i]);
    let bb = pool.filled(n, b.ncols(), |i, j| b[(i, j)] / d[i]);
    let t_short = t / f64::from(1u32 << (m - 1));
    let norm = (0..n)
        .map(|j| (0..n).map(|i| x.at(i, j).abs()).sum::<f64>())
        .fold(0.0, f64::max)
        * t_short;
    let k = if norm > 0.5 {
        (norm / 0.5).log2().ceil() as i32
    } else {
        0
    };
    let h0 = t_short / 2f64.powi(k);
    x.scale(h0);
    // S = sum_{j<=12} X^j / (j+1)!, truncation below 0.5^13 / 14!, by
    // Paterson-Stockmeyer: S = B0 + X^4 (B1 + X^4 (B2 + X^4 B3)) with
    // B_k = sum_i c_{4k+i} X^i: six products instead of twelve.
    let coef = |j: i32| 1.0 / (1..=j + 1).map(f64::from).product::<f64>();
    let x2 = pool.mul(&x, &x);
    let x3 = pool.mul(&x2, &x);
    let x4 = pool.mul(&x2, &x2);
    // s <- B_k + X^4 s, from s = B_3 = c_12 I.
    let mut s = pool.zeros(n, n);
    let mut tmp = pool.zeros(n, n);
    s.add_diagonal(coef(12));
    for k in (0..3).rev() {
        x4.mul_into(&s, &mut tmp);
        std::mem::swap(&mut s, &mut tmp);
        s.add_diagonal(coef(4 * k));
        s.axpy(coef(4 * k + 1), &x);
        s.axpy(coef(4 * k + 2), &x2);
        s.axpy(coef(4 * k + 3), &x3);
    }
    let mut phi = pool.mul(&x, &s);
    phi.add_diagonal(1.0);
    let mut psib = pool.mul(&s, &bb);
    psib.scale(h0);
    for used in [x, x2, x3, x4, s, bb] {
        pool.give(used);
    }
    // (The balancing factors are powers of 2: unbalancing is exact.)
    let inv_d: Vec<f64> = d.iter().map(|x| 1.0 / x).collect();
    let ones = vec![1.0; psib.cols];
    let mut out = Vec::with_capacity(m);
    let mut next_phi = tmp;
    let mut prod = pool.zeros(n, psib.cols);
    for step in 0..k + m as i32 - 1 {
        if step >= k {
            out.push((pool.scaled(&phi, &d, &inv_d), pool.scaled(&psib, &d, &ones)));
        }
        phi.mul_into(&psib, &mut prod);
        psib.axpy(1.0, &prod);
        phi.mul_into(&phi, &mut next_phi);
        std::mem::swap(&mut phi, &mut next_phi);
    }
    out.push((pool.scaled(&phi, &d, &inv_d), pool.scaled(&psib, &d, &ones)));
    for used in [phi, psib, next_phi, prod] {
        pool.give(used);
    }
    out
}

/// Rows that the configuration pins: stuck relative velocities and held
/// wheels stay exactly 0 (the first list), a stuck clutch's disc turns with
/// the engine (a row copied `(from, to)`).
pub(crate) fn pinned(
    l: Layout,
    cfg: &Config,
) -> (impl Iterator<Item = usize>, Option<(usize, usize)>) {
    let stuck = cfg.stuck;
    let zero = (0..l.n)
        .filter(move |&i| stuck >> i & 1 == 1)
        .map(|i| i + 2)
        .chain(cfg.wheel_stuck.then_some(l.wv()))
        .chain((cfg.engine == 0).then_some(l.we()));
    (zero, cfg.clutch_stuck.then_some((l.we(), l.wc())))
}

/// [`pinned`] on `e^{A h}` and `Psi(h) B`.
pub(crate) fn pin(l: Layout, cfg: &Config, phi: &mut DMatrix<f64>, psib: &mut DMatrix<f64>) {
    let (zero, copy) = pinned(l, cfg);
    for r in zero {
        phi.row_mut(r).fill(0.0);
        psib.row_mut(r).fill(0.0);
    }
    if let Some((from, to)) = copy {
        phi.set_row(to, &phi.row(from).clone_owned());
        psib.set_row(to, &psib.row(from).clone_owned());
    }
}

/// [`pinned`] in the padded form.
pub(crate) fn pin_padded(l: Layout, cfg: &Config, phi: &mut Padded, psib: &mut Padded) {
    let (zero, copy) = pinned(l, cfg);
    for r in zero {
        phi.fill_row(r, 0.0);
        psib.fill_row(r, 0.0);
    }
    if let Some((from, to)) = copy {
        phi.copy_row(from, to);
        psib.copy_row(from, to);
    }
}

/// Instantaneous energy flows at a state, W, in the order of [`Flows`].
#[derive(Copy, Clone, Debug, Default)]
pub(crate) struct Flows {
    pub(crate) combustion: f64,
    pub(crate) engine_friction: f64,
    pub(crate) clutch_slip: f64,
    pub(crate) damper: f64,
    pub(crate) axle: f64,
    pub(crate) wheel_friction: f64,
    pub(crate) aero: f64,
    pub(crate) grade: f64,
    pub(crate) gb_input: f64,
    pub(crate) viscous: f64,
    pub(crate) mesh_damping: f64,
    pub(crate) sync_friction: f64,
}

pub(crate) fn flows(dl: &Driveline, cfg: &Config, x: &[f64], f: &[f64], w: &mut [f64]) -> Flows {
    let gb = &dl.gearbox;
    let p = &dl.params;
    let n = gb.n;
    let l = Layout { n };
    let s = gb.s();
    for r in 0..n + 2 {
        w[r] = (0..n + 2).map(|k| gb.t[(r, k)] * x[k]).sum();
    }
    let (we, wc, thd, tha, wv) = (x[l.we()], x[l.wc()], x[l.thd()], x[l.tha()], x[l.wv()]);
    let c_p = p.damper_stiffness_nm_rad * thd + p.damper_damping_nm_s_rad * (wc - w[0]);
    let w_fd = w[s] / p.final_drive_ratio;
    let t_axle = p.axle_stiffness_nm_rad * tha + p.axle_damping_nm_s_rad * (w_fd - wv);
    let mut out = Flows {
        combustion: f[F_COMBUSTION] * we,
        engine_friction: (f64::from(cfg.engine) * p.engine_friction_nm
            + p.engine_friction_nm_s_rad * we)
            * we,
        clutch_slip: if cfg.clutch_stuck {
            0.0
        } else {
            f[F_CLUTCH] * (we - wc)
        },
        damper: p.damper_damping_nm_s_rad * (wc - w[0]).powi(2),
        axle: p.axle_damping_nm_s_rad * (w_fd - wv).powi(2),
        wheel_friction: if cfg.wheel_stuck {
            0.0
        } else {
            f[F_WHEEL] * wv
        },
        aero: f[F_AERO] * wv,
        grade: f[F_GRADE] * wv,
        gb_input: c_p * w[0] - t_axle / p.final_drive_ratio * w[s],
        viscous: (0..n + 2).map(|k| gb.b[k] * w[k] * w[k]).sum(),
        ..Flows::default()
    };
    for (i, &(a, b, tau)) in gb.meshes().iter().enumerate() {
        if cfg.contact[i] != Contact::Gap {
            let rel = w[a] - tau * w[b];
            out.mesh_damping += gb.params.gears[i].mesh_damping_nm_s_rad * rel * rel;
        }
        if cfg.stuck >> i & 1 == 0 {
            out.sync_friction += f[F_SYNC + i] * x[2 + i];
        }
    }
    out
}

impl Flows {
    pub(crate) fn add(&mut self, o: &Flows, w: f64) {
        self.combustion += w * o.combustion;
        self.engine_friction += w * o.engine_friction;
        self.clutch_slip += w * o.clutch_slip;
        self.damper += w * o.damper;
        self.axle += w * o.axle;
        self.wheel_friction += w * o.wheel_friction;
        self.aero += w * o.aero;
        self.grade += w * o.grade;
        self.gb_input += w * o.gb_input;
        self.viscous += w * o.viscous;
        self.mesh_damping += w * o.mesh_damping;
        self.sync_friction += w * o.sync_friction;
    }
}

pub(crate) fn add_flows(st: &mut DrivelineState, q: &Flows, h: f64) {
    let l = &mut st.ledger;
    l.combustion_j += h * q.combustion;
    l.engine_friction_j += h * q.engine_friction;
    l.clutch_slip_j += h * q.clutch_slip;
    l.damper_damping_j += h * q.damper;
    l.axle_damping_j += h * q.axle;
    l.wheel_friction_j += h * q.wheel_friction;
    l.aero_j += h * q.aero;
    l.grade_j += h * q.grade;
    let g = &mut st.gearbox.ledger;
    g.input_j += h * q.gb_input;
    g.viscous_j += h * q.viscous;
    g.mesh_damping_j += h * q.mesh_damping;
    g.friction_j += h * q.sync_friction;
}

/// Inputs of a control period that the pieces share.
pub(crate) struct Period {
    pub(crate) cap: [f64; MAX_EXACT_GEARS],
    pub(crate) clutch_cap: f64,
    pub(crate) hold: f64,
    pub(crate) t_grade: f64,
    /// `exp(-h_level / lag)` of the clutch actuator, per piece level.
    pub(crate) decay: [f64; LEVELS],
    pub(crate) decay_quiet: f64,
    pub(crate) command: f64,
}

/// The clutch actuator's decay factors over a period of `pieces` pieces of
/// `h` seconds: the same from one period to the next, kept in the scratch.
#[derive(Copy, Clone, Debug)]
pub(crate) struct Decays {
    pub(crate) key: (usize, u64, u64),
    pub(crate) half_period: f64,
    pub(crate) level: [f64; LEVELS],
    pub(crate) quiet: f64,
}

impl Decays {
    pub(crate) fn new(dl: &Driveline, h: f64, pieces: usize) -> Self {
        let lag = dl.params.clutch_actuator_lag_s;
        let length = |lv: usize| h / f64::from(1u32 << lv);
        Self {
            key: (pieces, h.to_bits(), lag.to_bits()),
            half_period: (-0.5 * pieces as f64 * h / lag).exp(),
            level: std::array::from_fn(|lv| (-length(lv) / lag).exp()),
            quiet: (-(QUIET_PIECES as f64) * h / lag).exp(),
        }
    }

    /// Kept ones if they still apply, else new ones.
    pub(crate) fn cached(
        kept: &mut Option<Decays>,
        dl: &Driveline,
        h: f64,
        pieces: usize,
    ) -> Decays {
        let key = (
            pieces,
            h.to_bits(),
            dl.params.clutch_actuator_lag_s.to_bits(),
        );
        match kept {
            Some(d) if d.key == key => *d,
            _ => *kept.insert(Self::new(dl, h, pieces)),
        }
    }
}

impl Period {
    /// The inputs held over a period, from the clutch actuator's engagement
    /// at its start.
    pub(crate) fn new(dl: &Driveline, engagement: f64, u: &DrivelineInputs, d: &Decays) -> Self {
        let p = &dl.params;
        let n = dl.gearbox.n;
        let command = u.clutch_command.clamp(0.0, 1.0);
        let (hold, t_grade) = dl.wheel_loads_nm(u);
        // The actuator's engagement at mid-period sets the capacity held over it.
        let clutch_mid = command + (engagement - command) * d.half_period;
        Self {
            cap: std::array::from_fn(|i| {
                if i < n {
                    dl.sync_capacity_nm(i, u)
                } else {
                    0.0
                }
            }),
            clutch_cap: p.clutch_capacity_nm(clutch_mid),
            hold,
            t_grade,
            decay: d.level,
            decay_quiet: d.quiet,
            command,
        }
    }
}

/// The forcing `f` of a configuration at state `x`.
pub(crate) fn forcing(
    dl: &Driveline,
    cfg: &Config,
    per: &Period,
    comb: f64,
    x: &[f64],
    f: &mut [f64],
) {
    let l = Layout { n: dl.gearbox.n };
    f.fill(0.0);
    f[F_ONE] = 1.0;
    f[F_COMBUSTION] = comb;
    f[F_CLUTCH] = if cfg.clutch_stuck {
        0.0
    } else {
        per.clutch_cap * (x[l.we()] - x[l.wc()]).signum()
    };
    f[F_WHEEL] = if cfg.wheel_stuck {
        0.0
    } else {
        per.hold * x[l.wv()].signum()
    };
    f[F_GRADE] = per.t_grade;
    f[F_AERO] = dl.aero_nm(x[l.wv()]);
    for i in 0..l.n {
        if cfg.stuck >> i & 1 == 0 {
            f[F_SYNC + i] = per.cap[i] * x[2 + i].signum();
        }
        f[l.flank(i)] = match cfg.contact[i] {
            Contact::Drive => 1.0,
            Contact::Coast => -1.0,
            Contact::Gap => 0.0,
        };
    }
}

#[cfg(test)]
mod key_tests {
    use super::*;

    #[test]
    fn a_key_gives_back_its_configuration() {
        let mut contact = [Contact::Gap; MAX_EXACT_GEARS];
        contact[0] = Contact::Drive;
        contact[5] = Contact::Coast;
        for (engine, ledger) in [(0, false), (1, true), (-1, false)] {
            let cfg = Config {
                contact,
                stuck: 0b10_0001,
                clutch_stuck: true,
                wheel_stuck: false,
                engine,
            };
            assert_eq!(Config::from_key(cfg.key(ledger), 6), Some((cfg, ledger)));
            // Not a configuration of a 5-gear driveline (gear 6 in contact).
            assert_eq!(Config::from_key(cfg.key(ledger), 5), None);
        }
        assert_eq!(Config::from_key(1 << 60, 6), None, "unknown bits");
        assert_eq!(Config::from_key(1 << 51, 6), None, "backwards but at rest");
        assert_eq!(Config::from_key(3, 6), None, "contact code 3");
    }
}
