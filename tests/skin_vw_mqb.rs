//! The `vw_mqb` skin in memory (no CAN): the TCU, the simulated engine ECU
//! and the driver tool built from `skins/vw_mqb.toml` on opendbc's
//! `vw_mqb.dbc` drive the demo cycle through the skin's messages. Every
//! frame is written to `TCU_SKIN_LOG` (candump format) for the host-side
//! check with opendbc's own parser and packer
//! (`tests/python/test_skin_opendbc.py`).
//!
//! Ignored by a bare `cargo test`: the DBC comes from the installed opendbc
//! package (`TCU_DBC_PATH`), which `scripts/test.sh` sets up.

use std::fmt::Write as _;
use std::path::Path;

use tcu_emu::bus::Frame;
use tcu_emu::can::{Note, Peer};
use tcu_emu::config::{self, Overrides};
use tcu_emu::daemon::{build_driver, build_ecm, build_node};
use tcu_emu::peers::cycle::Cycle;
use tcu_emu::skin::{Skin, SkinError, search_path};
use tcu_emu::tcu::Output;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn deliver(frames: &[Frame], to: &mut [&mut dyn Peer], now_s: f64) {
    for f in frames {
        for p in to.iter_mut() {
            let _ = p.on_frame(now_s, f);
        }
    }
}

#[test]
#[ignore = "needs opendbc's vw_mqb.dbc in TCU_DBC_PATH (scripts/test.sh)"]
fn vw_mqb_skin_drives_the_demo_cycle_in_memory() {
    let skin = Skin::load(&root().join("skins/vw_mqb.toml"), &search_path())
        .unwrap_or_else(|e| panic!("{e}"));
    let settings = config::with_skin(
        config::load(None, &Overrides::default()).expect("defaults"),
        skin,
    );
    let cycle = Cycle::load(&root().join("tests/cycles/demo.toml")).expect("cycle");
    let duration_s = cycle.duration_s;
    let mut node = build_node(&settings).expect("node");
    let mut ecm = build_ecm(&settings).expect("ecm");
    let mut driver = build_driver(&settings, cycle).expect("driver");
    let names: Vec<&str> = node.tx_messages().map(|(n, _)| n).collect();
    for want in [
        "Getriebe_11",
        "Getriebe_12",
        "Getriebe_13",
        "Getriebe_14",
        "PLANT_Engine",
    ] {
        assert!(names.contains(&want), "the TCU sends {want}: {names:?}");
    }
    node.start_schedule(0.0);
    let (mut out, mut notes) = (Vec::new(), Vec::<Note>::new());
    let mut log = String::new();
    let mut targets = Vec::new();
    let mut limp = 0;
    let steps = (duration_s / 1e-3) as usize;
    for k in 0..steps {
        let now_s = k as f64 * 1e-3;
        out.clear();
        if k % 10 == 0 {
            driver.tick(now_s, &mut out, &mut notes);
            ecm.tick(now_s, &mut out, &mut notes);
        }
        node.tick(now_s, &mut out, &mut notes);
        for f in &out {
            let _ = write!(log, "({now_s:.6}) vcan0 {:03X}#", f.id.raw);
            for b in &f.data {
                let _ = write!(log, "{b:02X}");
            }
            log.push('\n');
        }
        deliver(&out, &mut [&mut node, &mut ecm, &mut driver], now_s);
        notes.clear();
        let t = node.core().output(Output::GearTarget) as u8;
        if targets.last() != Some(&t) {
            targets.push(t);
        }
        if node.core().output(Output::LimpHome) > 0.5 && now_s > 0.5 {
            limp += 1;
        }
    }
    println!("vw_mqb skin, demo cycle: GE_Zielgang sequence {targets:?}");
    print!("{}", node.summary());
    for g in 1..=6u8 {
        assert!(targets.contains(&g), "gear {g} never targeted: {targets:?}");
    }
    let top = targets.iter().position(|t| *t == 6).expect("6th");
    assert!(
        targets[top..].contains(&1),
        "back to 1st after 6th: {targets:?}"
    );
    assert_eq!(limp, 0, "periods in limp-home on a healthy drive");
    for (name, dir, st) in node.stats() {
        if dir == "rx" {
            assert!(st.received > 0, "{name}: nothing received");
            assert_eq!(st.dropped(), 0, "{name}: {st:?}");
        }
    }
    if let Some(p) = std::env::var_os("TCU_SKIN_LOG") {
        std::fs::write(&p, log).expect("log");
    }
}

#[test]
fn a_skin_naming_what_its_dbc_lacks_is_refused_with_file_and_line() {
    let dir = std::env::temp_dir().join(format!("tcu-skin-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    std::fs::copy(root().join("dbc/tcu.dbc"), dir.join("c.dbc")).expect("copy");
    let cases = [
        (
            "[signals]\ngear_actual = \"TCU_Status.Gear\"\n",
            3,
            "has no signal Gear",
        ),
        (
            "[signals]\ngear_actual = \"Nope.Gear\"\n",
            3,
            "no message Nope",
        ),
        ("[cycle_ms]\nNope = 10\n", 3, "no message Nope"),
        (
            "[e2e.TCU_Status]\nprofile = \"P99\"\nchecksum = \"CRC\"\n",
            2,
            "unknown E2E profile \"P99\"",
        ),
        (
            "[e2e.TCU_Status]\nprofile = \"P02\"\nchecksum = \"CRC\"\ndata_id = 5\n",
            2,
            "takes data_id_list",
        ),
        (
            "[e2e.TCU_Status]\nprofile = \"P11\"\nchecksum = \"Checksum\"\ndata_id = 5\n",
            2,
            "no signal Checksum",
        ),
        ("bench_messages = [\"X\"]\n", 2, "without bench_dbc"),
        ("colour = 1\n", 2, "unknown field"),
    ];
    for (body, line, what) in cases {
        let path = dir.join("s.toml");
        std::fs::write(&path, format!("dbc = \"c.dbc\"\n{body}")).expect("write");
        let e = Skin::load(&path, &[]).expect_err(body);
        let text = e.to_string();
        assert!(matches!(e, SkinError::Invalid { .. }), "{text}");
        assert!(
            text.starts_with(&format!("{}:{line}:", path.display())),
            "{body}: {text}"
        );
        assert!(text.contains(what), "{body}: {text}");
    }
    std::fs::write(dir.join("s.toml"), "dbc = \"none.dbc\"\n").expect("write");
    let e = Skin::load(&dir.join("s.toml"), &[]).expect_err("no dbc");
    assert!(
        e.to_string().contains("none.dbc") && e.to_string().contains(":1:"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
