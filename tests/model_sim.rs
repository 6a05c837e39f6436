//! The shipped scenarios run, give the documented CSV columns and balance energy.

// Matrix notation of the paper (w, z, h, a, b, ...), index loops over
// matrix entries, and stick/slip variables that are exactly 0 by design.
#![allow(
    clippy::many_single_char_names,
    clippy::similar_names,
    clippy::float_cmp,
    clippy::needless_range_loop
)]

use std::path::Path;

use tcu_emu::sim::scenario as sim;

fn run(name: &str) -> (String, sim::Summary) {
    run_with(name, None)
}

/// A shipped scenario, with the gearbox rig's integrator set if `integrator`.
fn run_with(name: &str, integrator: Option<&str>) -> (String, sim::Summary) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/scenarios")
        .join(name);
    let mut text = std::fs::read_to_string(&path).expect("scenario");
    if let Some(i) = integrator {
        assert!(text.contains("\n[gearbox_rig]\n"));
        text = text.replace(
            "\n[gearbox_rig]\n",
            &format!("\n[gearbox_rig]\nintegrator = \"{i}\"\n"),
        );
    }
    let sc = sim::parse(&path, &text).expect("valid scenario");
    let mut out = Vec::new();
    let s = sim::run(&sc, &mut out, &mut |_| {}).expect("runs");
    (String::from_utf8(out).expect("utf8"), s)
}

#[test]
fn gearbox_rig_scenarios() {
    for (name, integrator) in [
        "locked_run_up.toml",
        "sync_1_2.toml",
        "backlash_reversal.toml",
    ]
    .into_iter()
    .flat_map(|n| [(n, "substep"), (n, "exact")])
    {
        let (csv, s) = run_with(name, Some(integrator));
        let header: Vec<&str> = csv.lines().next().expect("header").split(',').collect();
        let gears = ["1", "2", "3", "4", "5", "6", "R"];
        let mut want = vec!["t".to_string(), "w_p".into()];
        want.extend(gears.iter().map(|g| format!("w_{g}")));
        want.push("w_s".into());
        for p in ["theta", "f", "v", "F", "stuck"] {
            want.extend(gears.iter().map(|g| format!("{p}_{g}")));
        }
        want.extend(
            [
                "energy_j",
                "input_j",
                "viscous_j",
                "mesh_damping_j",
                "friction_j",
                "energy_residual_j",
                "sync_events",
                "contact_events",
            ]
            .map(String::from),
        );
        assert_eq!(header, want, "{name}");
        assert!(s.diverged.is_none());
        assert!(s.rows > 900, "{name}: {} rows", s.rows);
        if integrator == "exact" {
            assert!(s.exact_pieces > s.fine_pieces, "{name}: {s:?}");
        } else {
            assert_eq!(s.exact_pieces + s.fine_pieces, 0, "{name}");
        }
        let col = |h: &str| want.iter().position(|x| x == h).expect("column");
        let mut counted = 0.0;
        let mut last: Vec<f64> = Vec::new();
        for line in csv.lines().skip(1) {
            let row: Vec<f64> = line
                .split(',')
                .map(|x| x.parse().expect("number"))
                .collect();
            assert_eq!(row.len(), want.len());
            assert!(row.iter().all(|x| x.is_finite()), "{name}: {line}");
            // A stuck synchronizer's slip is exactly 0.
            for g in gears {
                if row[col(&format!("stuck_{g}"))] == 1.0 {
                    assert_eq!(row[col(&format!("v_{g}"))], 0.0, "{name}: {line}");
                }
            }
            counted += row[col("sync_events")] + row[col("contact_events")];
            last = row;
        }
        // The event columns count every event of the run (none after the last row).
        assert_eq!(counted as usize, s.events, "{name}");
        let r = last[col("energy_residual_j")];
        assert!(
            (r - s.energy_residual_j).abs() <= 1e-3 * s.energy_residual_j.abs() + 1e-12,
            "{name}: {r} vs {}",
            s.energy_residual_j
        );
        assert!(
            s.energy_residual_j.abs() < 2e-5 * s.energy_scale_j,
            "{name} ({integrator}): residual {} of {}",
            s.energy_residual_j,
            s.energy_scale_j
        );
    }
}

#[test]
fn sync_scenario_locks_2nd_and_holds_it_exactly() {
    let (csv, _) = run("sync_1_2.toml");
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().expect("num")).collect())
        .collect();
    // Column of v_2: t, w_p, 7 wheels, w_s, 7 theta, 7 f, then v_1, v_2...
    let v2 = 1 + 1 + 7 + 1 + 7 + 7 + 1;
    let lock = rows
        .iter()
        .position(|r| r[0] > 0.012 && r[v2] == 0.0)
        .expect("2nd locks");
    let t_lock = rows[lock][0];
    assert!(t_lock > 0.03 && t_lock < 0.06, "locked at {t_lock}");
    // Backlash rattle right after locking may break the 40 N m cone loose
    // briefly; once the dog clutch is in (t > 0.1 s) the slip is exactly 0.
    assert!(
        rows.iter().filter(|r| r[0] > 0.1001).all(|r| r[v2] == 0.0),
        "dog clutch holds exactly"
    );
    let (w_p, w_s) = (rows[rows.len() - 1][1], rows[rows.len() - 1][9]);
    assert!(
        (w_p / w_s / 2.1 - 1.0).abs() < 1e-3,
        "in 2nd at the end: {w_p} / {w_s}"
    );
}

#[test]
fn driveline_scenario_launches_and_shifts() {
    let (csv, s) = run("launch_shift_1_2.toml");
    assert!(s.diverged.is_none());
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().expect("num")).collect())
        .collect();
    let last = &rows[rows.len() - 1];
    // t, w_e, w_c, w_p, w_s, v_kmh, ...: in 2nd with the clutch stuck, moving.
    assert!(
        (last[3] / last[4] / 2.1 - 1.0).abs() < 1e-2,
        "in 2nd: {} / {}",
        last[3],
        last[4]
    );
    assert_eq!(last[10], 2.0, "clutch stuck at the end");
    assert!(last[5] > 15.0, "vehicle speed {} km/h", last[5]);
    assert!(
        s.energy_residual_j.abs() < 1e-4 * s.energy_scale_j,
        "residual {} of {}",
        s.energy_residual_j,
        s.energy_scale_j
    );
}
