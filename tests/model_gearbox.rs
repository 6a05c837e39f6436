//! The gearbox model against exact results and invariants
//! (../shared/model-notes.md). Tolerances are stated at each assertion.

// Matrix notation of the paper (w, z, h, a, b, ...), index loops over
// matrix entries, and stick/slip variables that are exactly 0 by design.
#![allow(
    clippy::many_single_char_names,
    clippy::similar_names,
    clippy::float_cmp,
    clippy::needless_range_loop
)]

use nalgebra::{DMatrix, DVector};
use tcu_emu::model::{Event, Gearbox, GearboxInputs, GearboxParams, GearboxState, Shaft};

const H: f64 = 1e-5;

fn six_speed() -> GearboxParams {
    let mut p = GearboxParams::default();
    p.gears.retain(|g| g.name != "R");
    p
}

fn inputs(gb: &Gearbox, c_p: f64, c_s: f64, cap: &[(usize, f64)]) -> GearboxInputs {
    let mut capacity_nm = vec![0.0; gb.n];
    for &(i, k) in cap {
        capacity_nm[i] = k;
    }
    GearboxInputs {
        c_p_nm: c_p,
        c_s_nm: c_s,
        capacity_nm,
    }
}

#[test]
fn transformation_matches_the_paper() {
    let gb = Gearbox::new(&six_speed()).expect("valid");
    let dim = gb.n + 2;
    let eye = DMatrix::<f64>::identity(dim, dim);
    assert!(
        (&gb.t * &gb.t_inv - &eye).norm() < 1e-12,
        "T T^-1 = I to 1e-12"
    );
    assert!(
        (gb.t.determinant().abs() - 1.0).abs() < 1e-12,
        "|det T| = 1"
    );
    let jmax = gb.j.max();
    for r in 0..dim {
        for c in 0..dim {
            let off_block = (r < 2 || c < 2) && r != c;
            if off_block {
                assert!(
                    gb.j_t[(r, c)].abs() < 1e-12 * jmax,
                    "J_T block diagonal at ({r},{c})"
                );
            }
        }
    }
    assert!(
        (gb.j_t[(0, 0)] - gb.delta1).abs() < 1e-15 && (gb.j_t[(1, 1)] - gb.delta2).abs() < 1e-15
    );
    // D T = [0 | I]: the relative coordinates are the synchronizer slips, and
    // the first two rows of T^T D^T vanish (no friction in the main dynamics).
    let dt = &gb.d * &gb.t;
    for r in 0..gb.n {
        for c in 0..dim {
            let want = if c == r + 2 { 1.0 } else { 0.0 };
            assert!((dt[(r, c)] - want).abs() < 1e-12);
        }
    }
    // inv(J_T2) equals the paper's closed form (gears 3-6 on the primary,
    // 1-2 on the secondary), to 1e-10 relative.
    let (jp, js) = (gb.j[0], gb.j[gb.s()]);
    for r in 0..gb.n {
        for c in 0..gb.n {
            let (gr, gc) = (&gb.params.gears[r], &gb.params.gears[c]);
            let want = match (gr.idle_on, gc.idle_on) {
                (Shaft::Primary, Shaft::Primary) if r == c => {
                    (jp + gr.inertia_kg_m2) / (jp * gr.inertia_kg_m2)
                }
                (Shaft::Primary, Shaft::Primary) => 1.0 / jp,
                (Shaft::Secondary, Shaft::Secondary) if r == c => {
                    (js + gr.inertia_kg_m2) / (js * gr.inertia_kg_m2)
                }
                (Shaft::Secondary, Shaft::Secondary) => 1.0 / js,
                _ => 0.0,
            };
            assert!(
                (gb.a[(r, c)] - want).abs() <= 1e-10 * want.abs().max(1.0),
                "A[{r},{c}] = {} vs {want}",
                gb.a[(r, c)]
            );
        }
    }
}

#[test]
fn friction_never_enters_the_main_dynamics() {
    let gb = Gearbox::new(&GearboxParams::default()).expect("valid");
    let mut w = DVector::from_element(gb.n + 2, 0.0);
    w[0] = 300.0;
    for i in 0..gb.n {
        w[i + 1] = 150.0 + 10.0 * i as f64;
    }
    w[gb.s()] = 120.0;
    let theta = DVector::from_element(gb.n, 0.0);
    let base = GearboxState::new(&gb, &w, &theta);
    let mut a = base.clone();
    let mut b = base.clone();
    gb.step(&mut a, &inputs(&gb, 50.0, 10.0, &[]), H, &mut Vec::new());
    gb.step(
        &mut b,
        &inputs(&gb, 50.0, 10.0, &[(0, 40.0), (1, 300.0), (3, 40.0)]),
        H,
        &mut Vec::new(),
    );
    // Exactly the same main dynamics whatever the synchronizer torques.
    assert_eq!(a.z()[0], b.z()[0]);
    assert_eq!(a.z()[1], b.z()[1]);
    assert_ne!(a.z()[2], b.z()[2]);
}

/// Locked gear `k`, others released without drag, constant torque, start at
/// rest on the drive flank.
fn locked_run(k: usize, c_p: f64, t_end: f64) -> (Gearbox, GearboxState, f64, f64) {
    let gb = Gearbox::new(&six_speed()).expect("valid");
    let w = DVector::zeros(gb.n + 2);
    let mut theta = DVector::zeros(gb.n);
    theta[k] = gb.params.gears[k].backlash_rad;
    let mut st = GearboxState::new(&gb, &w, &theta);
    let u = inputs(&gb, c_p, 0.0, &[(k, gb.params.dog_capacity_nm)]);
    let mut ev = Vec::new();
    let steps = (t_end / H).round() as usize;
    let mut flips = 0usize;
    for _ in 0..steps {
        gb.step(&mut st, &u, H, &mut ev);
        assert!(st.stuck[k], "the engaged gear must stay stuck");
        // No chattering: the stuck slip is exactly zero at every step.
        assert_eq!(st.z()[2 + k], 0.0);
        flips += usize::from(st.z()[2 + k] != 0.0);
    }
    assert_eq!(flips, 0);
    // Rigid mode: M w_p' = C_p - beta w_p with M = r^T J r, beta = r^T B r.
    let r = gb.rigid_mode(k);
    let m: f64 = (0..r.len()).map(|i| gb.j[i] * r[i] * r[i]).sum();
    let beta: f64 = (0..r.len()).map(|i| gb.b[i] * r[i] * r[i]).sum();
    let exact = c_p / beta * (1.0 - (-beta * t_end / m).exp());
    (gb, st, exact, m)
}

#[test]
fn locked_gear_accelerates_as_the_rigid_mode() {
    for k in [0usize, 1, 3, 5] {
        let (gb, st, exact_wp, m) = locked_run(k, 100.0, 0.2);
        let w = st.w(&gb);
        let rel = (w[0] - exact_wp).abs() / exact_wp;
        assert!(
            rel < 1e-4,
            "gear {}: w_p {} vs rigid {exact_wp} (rel {rel:e}), M = {m}",
            k + 1,
            w[0]
        );
        let ratio = w[0] / w[gb.s()];
        let tau = gb.params.gears[k].ratio;
        assert!(
            (ratio / tau - 1.0).abs() < 1e-6,
            "gear {}: w_p/w_s = {ratio} vs {tau}",
            k + 1
        );
        // Leaving out the idle wheels would be an error of several percent in 1st.
        if k == 0 {
            let jp_js_only = gb.j[0] + gb.j[gb.s()] / (tau * tau);
            assert!(m / jp_js_only > 1.05);
        }
    }
}

/// Secondary cluster given a vehicle-like extra inertia; gear 1 released,
/// gear 2 synchronizing with the clutch open (`C_p` = 0).
fn upshift_1_2() -> (GearboxParams, DVector<f64>) {
    let mut p = six_speed();
    p.secondary_inertia_kg_m2 += 5.0; // vehicle reflected to the secondary
    let w_s: f64 = 100.0;
    let tau1 = p.gears[0].ratio;
    let mut w = DVector::zeros(p.gears.len() + 2);
    w[0] = tau1 * w_s;
    let s = p.gears.len() + 1;
    w[s] = w_s;
    for (i, g) in p.gears.iter().enumerate() {
        w[i + 1] = match g.idle_on {
            Shaft::Secondary => w[0] / g.ratio,
            Shaft::Primary => g.ratio * w_s,
        };
    }
    (p, w)
}

fn sync_inputs(gb: &Gearbox, target: usize, cone_nm: f64) -> GearboxInputs {
    let mut cap = vec![gb.params.sync_drag_nm; gb.n];
    cap[target] = cone_nm;
    GearboxInputs {
        c_p_nm: 0.0,
        c_s_nm: 0.0,
        capacity_nm: cap,
    }
}

/// The two rigid clusters (primary with the wheels idle on the secondary;
/// secondary with the wheels idle on the primary), with viscous and drag torques, integrated
/// with RK4 at 1e-6 s until the target slip vanishes.
fn two_cluster_sync_time(gb: &Gearbox, w0: &DVector<f64>, u: &GearboxInputs, target: usize) -> f64 {
    let gears = &gb.params.gears;
    let s = gb.s();
    let rate = |wp: f64, ws: f64| -> (f64, f64, f64) {
        let (mut ia, mut ib) = (gb.j[0], gb.j[s]);
        let (mut ta, mut tb) = (-gb.b[0] * wp, -gb.b[s] * ws);
        for (i, g) in gears.iter().enumerate() {
            let k = u.capacity_nm[i];
            match g.idle_on {
                Shaft::Secondary => {
                    let wi = wp / g.ratio;
                    ia += g.inertia_kg_m2 / (g.ratio * g.ratio);
                    ta -= g.viscous_nm_s_rad * wi / g.ratio;
                    let f = k * (wi - ws).signum();
                    ta -= f / g.ratio;
                    tb += f;
                }
                Shaft::Primary => {
                    let wi = g.ratio * ws;
                    ib += g.inertia_kg_m2 * g.ratio * g.ratio;
                    tb -= g.viscous_nm_s_rad * wi * g.ratio;
                    let f = k * (wp - wi).signum();
                    ta -= f;
                    tb += f * g.ratio;
                }
            }
        }
        let slip = match gears[target].idle_on {
            Shaft::Secondary => wp / gears[target].ratio - ws,
            Shaft::Primary => wp - gears[target].ratio * ws,
        };
        (ta / ia, tb / ib, slip)
    };
    let (mut wp, mut ws) = (w0[0], w0[s]);
    let h = 1e-6;
    let mut t = 0.0;
    let s0 = rate(wp, ws).2.signum();
    loop {
        let (a1, b1, _) = rate(wp, ws);
        let (a2, b2, _) = rate(wp + 0.5 * h * a1, ws + 0.5 * h * b1);
        let (a3, b3, _) = rate(wp + 0.5 * h * a2, ws + 0.5 * h * b2);
        let (a4, b4, _) = rate(wp + h * a3, ws + h * b3);
        let (nwp, nws) = (
            wp + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4),
            ws + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4),
        );
        let slip_new = rate(nwp, nws).2;
        if slip_new * s0 <= 0.0 {
            let slip_old = rate(wp, ws).2;
            return t + h * slip_old / (slip_old - slip_new);
        }
        wp = nwp;
        ws = nws;
        t += h;
        assert!(t < 5.0, "two-cluster model never synchronises");
    }
}

#[test]
fn synchronization_time_matches_the_two_cluster_model() {
    let (p, w0) = upshift_1_2();
    let gb = Gearbox::new(&p).expect("valid");
    let u = sync_inputs(&gb, 1, 40.0);
    let mut st = GearboxState::new(&gb, &w0, &DVector::zeros(gb.n));
    st.stuck.iter_mut().for_each(|s| *s = false);
    let mut ev = Vec::new();
    let mut t_sync = None;
    let e0 = st.energy(&gb);
    while st.t_s < 1.0 {
        ev.clear();
        gb.step(&mut st, &u, H, &mut ev);
        if ev.contains(&Event::SyncLocked { gear: 1 }) && t_sync.is_none() {
            t_sync = Some(st.t_s);
            break;
        }
    }
    let t_sync = t_sync.expect("gear 2 synchronises");
    let t_ref = two_cluster_sync_time(&gb, &w0, &u, 1);
    assert!(
        (t_sync - t_ref).abs() < 0.01 * t_ref,
        "sync time {t_sync} s vs two-cluster {t_ref} s (1 %)"
    );
    // The textbook estimate J_reflected * dw / K is only good to ~10 %.
    let tau2 = p.gears[1].ratio;
    let i_a: f64 = gb.j[0]
        + p.gears
            .iter()
            .filter(|g| g.idle_on == Shaft::Secondary)
            .map(|g| g.inertia_kg_m2 / (g.ratio * g.ratio))
            .sum::<f64>();
    let dw = (w0[0] / tau2 - w0[gb.s()]).abs();
    let simple = i_a * tau2 * tau2 * dw / 40.0;
    assert!(
        (t_sync - simple).abs() < 0.10 * simple,
        "sync time {t_sync} s vs J dw / K = {simple} s (10 %)"
    );
    println!(
        "1->2 synchronization: {t_sync:.5} s; two-cluster model {t_ref:.5} s; J dw/K {simple:.5} s"
    );
    let residual = st.energy(&gb)
        - e0
        - (st.ledger.input_j
            - st.ledger.viscous_j
            - st.ledger.mesh_damping_j
            - st.ledger.friction_j);
    assert!(
        residual.abs() < 2e-5 * e0,
        "energy residual {residual} J of {e0} J"
    );
}

fn energy_residual(gb: &Gearbox, st: &GearboxState, e0: f64) -> f64 {
    let l = st.ledger;
    st.energy(gb) - e0 - (l.input_j - l.viscous_j - l.mesh_damping_j - l.friction_j)
}

#[test]
fn torque_reversal_through_the_backlash_conserves_energy() {
    // Locked in 3rd, drive then coast torque: the mesh crosses the backlash.
    let (p, mut w0) = upshift_1_2();
    let gb = Gearbox::new(&p).expect("valid");
    let k = 2;
    let tau = p.gears[k].ratio;
    w0[0] = tau * w0[gb.s()];
    for (i, g) in p.gears.iter().enumerate() {
        w0[i + 1] = match g.idle_on {
            Shaft::Secondary => w0[0] / g.ratio,
            Shaft::Primary => g.ratio * w0[gb.s()],
        };
    }
    let mut st = GearboxState::new(&gb, &w0, &DVector::zeros(gb.n));
    for i in 0..gb.n {
        st.stuck[i] = i == k;
    }
    let e0 = st.energy(&gb);
    let mut ev = Vec::new();
    let mut contacts = 0;
    while st.t_s < 0.3 {
        let c_p = if st.t_s < 0.1 {
            80.0
        } else if st.t_s < 0.2 {
            -60.0
        } else {
            30.0
        };
        let mut cap = vec![p.sync_drag_nm; gb.n];
        cap[k] = p.dog_capacity_nm;
        ev.clear();
        gb.step(
            &mut st,
            &GearboxInputs {
                c_p_nm: c_p,
                c_s_nm: 0.0,
                capacity_nm: cap,
            },
            H,
            &mut ev,
        );
        contacts += ev
            .iter()
            .filter(|e| matches!(e, Event::ContactChanged { gear, .. } if *gear == k))
            .count();
        assert!(st.stuck[k]);
    }
    assert!(
        contacts >= 4,
        "the engaged mesh should cross the backlash both ways ({contacts} changes)"
    );
    let r = energy_residual(&gb, &st, e0);
    assert!(r.abs() < 2e-5 * e0, "energy residual {r} J of {e0} J");
}

#[test]
fn fast_method_agrees_with_the_naive_reference_and_converges() {
    // 1->2 synchronization from a state without impacts: compare shaft speeds
    // over the first 10 ms (before synchronization).
    let (p, w0) = upshift_1_2();
    let gb = Gearbox::new(&p).expect("valid");
    let u = sync_inputs(&gb, 1, 40.0);
    let t_end = 0.01;
    let run_fast = |h: f64| {
        let mut st = GearboxState::new(&gb, &w0, &DVector::zeros(gb.n));
        st.stuck.iter_mut().for_each(|s| *s = false);
        let steps = (t_end / h).round() as usize;
        for _ in 0..steps {
            gb.step(&mut st, &u, h, &mut Vec::new());
        }
        st.w(&gb)
    };
    let mut naive = GearboxState::new(&gb, &w0, &DVector::zeros(gb.n));
    let h_ref = 2e-8;
    for _ in 0..(t_end / h_ref).round() as usize {
        gb.step_naive(&mut naive, &u, h_ref, &mut Vec::new());
    }
    let w_ref = naive.w(&gb);
    let err = |w: &DVector<f64>| {
        (w[0] - w_ref[0])
            .abs()
            .max((w[gb.s()] - w_ref[gb.s()]).abs())
    };
    let (e1, e2) = (err(&run_fast(2e-5)), err(&run_fast(1e-5)));
    assert!(
        e2 < 0.1,
        "shaft speeds within 0.1 rad/s of the reference ({e2})"
    );
    println!(
        "fast vs naive reference at 10 ms: error {e1:.3e} rad/s at h=2e-5, {e2:.3e} at h=1e-5"
    );
    assert!(
        e2 < 0.7 * e1 || e2 < 1e-6,
        "first-order convergence: {e1} -> {e2}"
    );
}

#[test]
fn random_layouts_never_produce_nan_or_energy() {
    // A small deterministic generator (no dependency): 40 layouts.
    let mut seed = 0x2545_F491_4F6C_DD1Du64;
    let mut rnd = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    for case in 0..40 {
        let mut p = GearboxParams::default();
        let n = 1 + (rnd() * 7.0) as usize;
        p.gears.truncate(0);
        for i in 0..n {
            let mut g = GearboxParams::default().gears[i % 7].clone();
            g.ratio = (0.5 + 3.5 * rnd()) * if rnd() < 0.15 { -1.0 } else { 1.0 };
            g.idle_on = if rnd() < 0.5 {
                Shaft::Primary
            } else {
                Shaft::Secondary
            };
            g.inertia_kg_m2 = 5e-4 + 8e-3 * rnd();
            g.stiffness_nm_rad = 2e4 + 1.5e5 * rnd();
            g.backlash_rad = 2e-3 * rnd();
            g.mesh_damping_nm_s_rad = 5.0 * rnd();
            p.gears.push(g);
        }
        let gb = Gearbox::new(&p).expect("valid random layout");
        // Shafts at random speeds, wheels near their mesh speed (+-5 rad/s).
        let mut w = DVector::from_fn(n + 2, |_, _| 400.0 * (rnd() - 0.5));
        for (i, g) in p.gears.iter().enumerate() {
            w[i + 1] = match g.idle_on {
                Shaft::Secondary => w[0] / g.ratio,
                Shaft::Primary => g.ratio * w[n + 1],
            } + 10.0 * (rnd() - 0.5);
        }
        let theta = DVector::from_fn(n, |_, _| 4e-3 * (rnd() - 0.5));
        let mut st = GearboxState::new(&gb, &w, &theta);
        let e0 = st.energy(&gb);
        let cap: Vec<f64> = (0..n).map(|_| 100.0 * rnd()).collect();
        let u = GearboxInputs {
            c_p_nm: 0.0,
            c_s_nm: 0.0,
            capacity_nm: cap,
        };
        let mut ev = Vec::new();
        let h = gb.resolving_step(H);
        for _ in 0..(0.05 / h) as usize {
            gb.step(&mut st, &u, h, &mut ev);
        }
        assert!(
            st.z().iter().chain(st.theta.iter()).all(|x| x.is_finite()),
            "case {case}: NaN"
        );
        assert!(
            !ev.iter().any(|e| matches!(e, Event::Diverged { .. })),
            "case {case}: diverged"
        );
        // No input power: energy may only fall, up to the integration residual.
        let e = st.energy(&gb);
        assert!(
            e <= e0 * (1.0 + 1e-4) + 1e-9,
            "case {case}: energy created {e0} -> {e}"
        );
        // Random stiff meshes started off their mesh speeds rattle hard: the
        // semi-implicit step's energy error is a fraction of the impact energy,
        // so the bound is looser here than for the physical scenarios (2e-5).
        let r = energy_residual(&gb, &st, e0);
        assert!(
            r.abs() < 1e-3 * e0.max(1e-6),
            "case {case}: residual {r} of {e0}"
        );
    }
}

#[test]
fn invalid_parameters_are_rejected_naming_the_field() {
    let mut p = GearboxParams::default();
    p.gears[3].stiffness_nm_rad = 0.0;
    assert_eq!(
        Gearbox::new(&p).expect_err("zero stiffness").field,
        "gears[3].stiffness_nm_rad"
    );
}

#[test]
fn a_state_leaving_the_physical_range_is_reported_not_hidden() {
    // A speed of 2e6 rad/s, or a NaN deflection: one step reports Diverged
    // (the daemon turns it into a fault), and a sane state does not.
    let gb = Gearbox::new(&six_speed()).expect("valid");
    let u = inputs(&gb, 10.0, 0.0, &[]);
    let run = |w: DVector<f64>, theta: DVector<f64>| {
        let mut st = GearboxState::new(&gb, &w, &theta);
        let mut ev = Vec::new();
        gb.step(&mut st, &u, H, &mut ev);
        ev.iter().any(|e| matches!(e, Event::Diverged { .. }))
    };
    let w = DVector::from_fn(gb.n + 2, |i, _| 100.0 + i as f64);
    assert!(!run(w.clone(), DVector::zeros(gb.n)), "a sane state");
    let mut fast = w.clone();
    fast[0] = 2e6;
    assert!(run(fast, DVector::zeros(gb.n)), "2e6 rad/s");
    let mut theta = DVector::zeros(gb.n);
    theta[1] = f64::NAN;
    assert!(run(w, theta), "a NaN deflection");
}
