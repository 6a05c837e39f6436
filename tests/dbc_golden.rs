//! The DBC codec against golden vectors made by cantools, an independent
//! implementation: every frame of every `NAME.dbc.json` must decode to
//! `decoded` (integers exact, floats within 1e-9 relative) and encode back
//! to `encoded` byte for byte. DBC files without vectors must load or fail
//! with an error naming the file, never panic.
//!
//! Two sets of vectors, each test ignored by a bare `cargo test` (they need
//! inputs made outside it) and run by `scripts/test.sh`, which says plainly
//! when one did not run:
//! - `fixture_golden_vectors`: the project's own fixture DBCs
//!   (`tests/fixtures/dbc`), vectors made by cantools in the test run
//!   (`tests/python/golden.py` into `TCU_FIXTURE_VECTORS`);
//! - `corpus_golden_vectors`: the shared corpus of real DBC files
//!   (`TCU_DBC_CORPUS`, default `../shared/dbc-corpus`), where it exists.
//!
//! `malformed_fixtures_name_the_file_and_the_line` always runs.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use tcu_emu::dbc::{Database, EncodeOptions, FrameId, Value};

fn manifest() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn dir_from_env(var: &str, default: Option<PathBuf>) -> PathBuf {
    let dir = std::env::var_os(var)
        .map(PathBuf::from)
        .or(default)
        .unwrap_or_default();
    assert!(
        dir.is_dir(),
        "{var}: no directory at {} (scripts/test.sh sets it up)",
        dir.display()
    );
    dir
}

/// `*.dbc` files in `dir` (`deep`: in its subdirectories instead).
fn dbc_files(dir: &Path, deep: bool) -> Vec<PathBuf> {
    let mut dirs = vec![dir.to_path_buf()];
    if deep {
        dirs = std::fs::read_dir(dir)
            .expect("read dir")
            .map(|e| e.expect("entry").path())
            .filter(|p| p.is_dir())
            .collect();
    }
    let mut out = Vec::new();
    for d in dirs {
        for f in std::fs::read_dir(&d).expect("read dir") {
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

/// What a walk over DBC files and their vectors found.
struct Report {
    /// Frames checked.
    total: usize,
    /// Files with vectors.
    with_vectors: usize,
}

/// Checks every file of `files` against its vectors (`vectors_of(dbc)`),
/// printing a line per directory; panics on any mismatch.
#[allow(clippy::too_many_lines)] // one walk over the files with its reporting
fn check(files: &[PathBuf], vectors_of: impl Fn(&Path) -> PathBuf) -> Report {
    let mut with_vectors = 0;
    // directory -> (files, frames passed, frames total)
    let mut per_dir: BTreeMap<String, (usize, usize, usize)> = BTreeMap::new();
    let mut failures = Vec::new();
    let mut clean_rejects = Vec::new();
    for path in files {
        let dir_name = path
            .parent()
            .and_then(|p| p.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let entry = per_dir.entry(dir_name).or_default();
        entry.0 += 1;
        let vectors = vectors_of(path);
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
        with_vectors += 1;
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
    for f in failures.iter().take(40) {
        eprintln!("MISMATCH {f}");
    }
    assert!(
        failures.is_empty(),
        "{} mismatches against cantools",
        failures.len()
    );
    Report {
        total,
        with_vectors,
    }
}

#[test]
#[ignore = "needs the shared DBC corpus (TCU_DBC_CORPUS or ../shared/dbc-corpus); scripts/test.sh runs it where it is"]
fn corpus_golden_vectors() {
    let dir = dir_from_env(
        "TCU_DBC_CORPUS",
        Some(manifest().join("..").join("shared").join("dbc-corpus")),
    );
    let files = dbc_files(&dir, true);
    assert!(
        files.len() > 120,
        "expected the whole corpus, found {} DBC files",
        files.len()
    );
    let r = check(&files, |p| PathBuf::from(format!("{}.json", p.display())));
    assert!(
        r.total > 20_000,
        "expected the corpus' ~23k frames, found {}",
        r.total
    );
}

#[test]
#[ignore = "needs golden vectors made by cantools (TCU_FIXTURE_VECTORS); scripts/test.sh makes them"]
fn fixture_golden_vectors() {
    let vectors = dir_from_env("TCU_FIXTURE_VECTORS", None);
    let files = dbc_files(&manifest().join("tests/fixtures/dbc"), false);
    assert!(files.len() >= 3, "fixtures: {files:?}");
    let r = check(&files, |p| {
        vectors.join(format!(
            "{}.json",
            p.file_name().expect("name").to_string_lossy()
        ))
    });
    assert_eq!(r.with_vectors, files.len(), "every fixture has vectors");
    // tests/python/golden.py makes 60 frames of every message.
    let messages: usize = files
        .iter()
        .map(|f| Database::load(f).expect("fixture loads").messages.len())
        .sum();
    assert_eq!(r.total, 60 * messages, "frames");
}

#[test]
fn malformed_fixtures_name_the_file_and_the_line() {
    for (name, line) in [("syntax.dbc", 14), ("truncated.dbc", 11)] {
        let path = manifest().join("tests/fixtures/dbc/bad").join(name);
        let e = Database::load(&path).expect_err(name).to_string();
        let at = format!("{}:{line}:", path.display());
        assert!(e.starts_with(&at), "{name}: {e}");
    }
}
