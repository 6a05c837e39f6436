//! Verifies the DBC codec against cantools' golden vectors in
//! `../shared/dbc-corpus` (read in place, never copied): every frame of every
//! `*.dbc.json` must decode to `decoded` (integers exact, floats within 1e-9
//! relative) and encode back to `encoded` byte for byte. DBC files without
//! vectors must load or fail with an error naming the file, never panic.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use tcu_emu::dbc::{Database, EncodeOptions, FrameId, Value};

fn corpus_dir() -> PathBuf {
    let dir = std::env::var_os("TCU_DBC_CORPUS").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/dbc-corpus"),
        PathBuf::from,
    );
    assert!(
        dir.is_dir(),
        "DBC corpus not found at {} (set TCU_DBC_CORPUS): this test must not be skipped",
        dir.display()
    );
    dir
}

fn dbc_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for sub in std::fs::read_dir(dir).expect("read corpus") {
        let sub = sub.expect("entry").path();
        if !sub.is_dir() {
            continue;
        }
        for f in std::fs::read_dir(&sub).expect("read dir") {
            let f = f.expect("entry").path();
            if f.extension().is_some_and(|e| e.eq_ignore_ascii_case("dbc")) {
                out.push(f);
            }
        }
    }
    out.sort();
    out
}

fn json_value(v: &serde_json::Value) -> Value {
    match v {
        serde_json::Value::Number(n) => n
            .as_i64()
            .map(|i| Value::Int(i128::from(i)))
            .or_else(|| n.as_u64().map(|u| Value::Int(i128::from(u))))
            .unwrap_or_else(|| Value::Float(n.as_f64().expect("number"))),
        other => panic!("non-numeric decoded value {other}"),
    }
}

fn close(expected: Value, got: Value) -> bool {
    match (expected, got) {
        (Value::Int(a), Value::Int(b)) => a == b,
        (e, g) => {
            let (e, g) = (e.as_f64(), g.as_f64());
            #[allow(clippy::float_cmp)] // exact equality first: it also covers infinities
            let exact = e == g;
            exact || (e - g).abs() <= 1e-9 * e.abs().max(g.abs())
        }
    }
}

fn hex(text: &str) -> Vec<u8> {
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).expect("hex"))
        .collect()
}

#[test]
#[allow(clippy::too_many_lines)] // one walk over the corpus with its reporting
fn corpus_golden_vectors() {
    let dir = corpus_dir();
    let files = dbc_files(&dir);
    assert!(
        files.len() > 120,
        "expected the whole corpus, found {} DBC files",
        files.len()
    );
    // directory -> (files, frames passed, frames total)
    let mut per_dir: BTreeMap<String, (usize, usize, usize)> = BTreeMap::new();
    let mut failures = Vec::new();
    let mut clean_rejects = Vec::new();
    for path in &files {
        let dir_name = path
            .parent()
            .and_then(|p| p.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let entry = per_dir.entry(dir_name).or_default();
        entry.0 += 1;
        let vectors = PathBuf::from(format!("{}.json", path.display()));
        let loaded = Database::load(path);
        if !vectors.exists() {
            // Must load, or fail with an error naming the file.
            if let Err(e) = loaded {
                let msg = e.to_string();
                assert!(
                    msg.contains(&*path.to_string_lossy()),
                    "error does not name the file: {msg}"
                );
                clean_rejects.push(msg);
            }
            continue;
        }
        let db = match loaded {
            Ok(db) => db,
            Err(e) => {
                failures.push(format!("{e} (cantools loads this file)"));
                continue;
            }
        };
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&vectors).expect("read json"))
                .expect("json");
        for frame in json["frames"].as_array().expect("frames") {
            entry.2 += 1;
            let raw = u32::try_from(frame["id"].as_u64().expect("id")).expect("id fits");
            let id = if frame["extended"].as_bool().expect("extended") {
                FrameId::extended(raw)
            } else {
                FrameId::standard(u16::try_from(raw).expect("standard id"))
            };
            let label = format!("{}: {} ({id})", path.display(), frame["message"]);
            let Some(msg) = db.message_by_id(id) else {
                failures.push(format!("{label}: message not found"));
                continue;
            };
            let data = hex(frame["data"].as_str().expect("data"));
            let expected: HashMap<String, Value> = frame["decoded"]
                .as_object()
                .expect("decoded")
                .iter()
                .map(|(k, v)| (k.clone(), json_value(v)))
                .collect();
            let mut ok = true;
            match msg.decode(&data) {
                Err(e) => {
                    failures.push(format!("{label}: decode failed: {e}"));
                    ok = false;
                }
                Ok(got) => {
                    let got: HashMap<&str, Value> = got
                        .iter()
                        .map(|(i, v)| (msg.signals[*i].name.as_str(), *v))
                        .collect();
                    if got.len() != expected.len() {
                        failures.push(format!(
                            "{label}: decoded {} signals, cantools {}",
                            got.len(),
                            expected.len()
                        ));
                        ok = false;
                    }
                    for (name, want) in &expected {
                        match got.get(name.as_str()) {
                            Some(v) if close(*want, *v) => {}
                            other => {
                                failures.push(format!(
                                    "{label}: {name} decoded {other:?}, cantools {want:?}"
                                ));
                                ok = false;
                            }
                        }
                    }
                }
            }
            match msg.encode(&expected, EncodeOptions::default()) {
                Ok(bytes) => {
                    let want = hex(frame["encoded"].as_str().expect("encoded"));
                    if bytes != want {
                        failures.push(format!(
                            "{label}: encoded {bytes:02X?}, cantools {want:02X?}"
                        ));
                        ok = false;
                    }
                }
                Err(e) => {
                    failures.push(format!("{label}: encode failed: {e}"));
                    ok = false;
                }
            }
            if ok {
                entry.1 += 1;
            }
        }
    }
    for (dir, (files, passed, total)) in &per_dir {
        println!("{dir}: {files} DBC files, {passed}/{total} golden frames pass");
    }
    for r in &clean_rejects {
        println!("rejected cleanly: {r}");
    }
    let total: usize = per_dir.values().map(|v| v.2).sum();
    assert!(
        total > 20_000,
        "expected the corpus' ~23k frames, found {total}"
    );
    for f in failures.iter().take(40) {
        eprintln!("MISMATCH {f}");
    }
    assert!(
        failures.is_empty(),
        "{} mismatches against cantools",
        failures.len()
    );
}
