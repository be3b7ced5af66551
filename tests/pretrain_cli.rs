//! End-to-end `spotlight pretrain` / `eval slots` / `viz` on the embedded sample (generated into a
//! per-test `SPOTLIGHT_CACHE`): SIGTERM + `--resume` continues bit for bit through the clip loader, and
//! the eval/viz commands read the run directory and score its held-out episodes.
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_spotlight");

const CONFIG: &str = r#"
[data]
source = "embedded"
[data.embedded]
episodes = 8
steps_min = 4
steps_max = 6
size = 32
[data.loader]
resolution = 32
batch_size = 2
clip_len = 2
normalize = false
shuffle_buffer = 4
holdout_fraction = 0.25
[backbone]
dim = 16
[model]
slot_dim = 16
feature_mlp_hidden = 16
slot_mlp_hidden = 0
decoder_hidden = [16]
[loss]
similarity_weight = 0.1
[optim.schedule]
warmup_steps = 5
[train]
steps = 300
log_every = 1
checkpoint_every = 7
threads = 1
"#;

fn losses(run: &Path) -> Vec<(u64, String)> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap_or_default()
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            // The JSON text of the float: serde_json prints the shortest round-trip form, so equal text = equal bits.
            (v["step"].as_u64().unwrap(), v["loss"].to_string())
        })
        .collect()
}

/// The binary with its cache (where the embedded sample is generated) inside the test's temp dir.
fn spotlight(tmp: &Path) -> Command {
    let mut c = Command::new(BIN);
    c.env("SPOTLIGHT_CACHE", tmp.join("cache"));
    c
}

fn pretrain(cfg: &Path, out: &Path, extra: &[&str]) -> Command {
    let mut c = spotlight(cfg.parent().unwrap());
    c.args(["pretrain", "--config"]).arg(cfg).arg("--out").arg(out).args(extra);
    c
}

#[test]
fn sigterm_then_resume_equals_uninterrupted_run() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("c.toml");
    std::fs::write(&cfg, CONFIG).unwrap();
    let (full, split) = (tmp.path().join("full"), tmp.path().join("split"));
    let out = pretrain(&cfg, &full, &[]).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("embedded sample generated"), "{stdout}");

    let child = pretrain(&cfg, &split, &[]).stdout(Stdio::piped()).stderr(Stdio::null()).spawn().unwrap();
    let t0 = Instant::now();
    while losses(&split).len() < 10 && t0.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap().success());
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "exit {:?}: {stdout}", out.status);
    assert!(stdout.contains("interrupted at step"), "{stdout}");
    let k = losses(&split).len();
    assert!(k < 300, "the run finished before the signal arrived");

    let out = pretrain(&cfg, &split, &["--resume"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("embedded sample cached"));
    assert_eq!(losses(&full).len(), 300);
    assert_eq!(losses(&full), losses(&split), "killed at step {k}: the resumed loss sequence differs");

    // eval slots --json and viz on the finished run.
    let out = spotlight(tmp.path()).args(["eval", "slots", "--checkpoint"]).arg(&split).args(["--json", "--batches", "2", "--num-slots", "3"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["step"], 300);
    assert_eq!(r["num_slots"], 3);
    assert_eq!(r["model"]["clips"], 4);
    for m in ["model", "untrained", "stripes", "patch_oracle"] {
        for key in ["fg_ari", "mbo", "video_fg_ari"] {
            let v = r[m][key].as_f64().unwrap();
            assert!((-1.0..=1.0).contains(&v), "{m}.{key} = {v}");
        }
    }
    let viz = tmp.path().join("viz");
    let out = spotlight(tmp.path()).args(["viz", "--checkpoint"]).arg(&split).arg("--out").arg(&viz).args(["--clips", "3"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let png = std::fs::read(viz.join("step-00000300.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // 2 frames × (frame | overlay + 4 px gap) wide, 3 clips × (32 + 4) high (IHDR width/height, big-endian).
    assert_eq!(u32::from_be_bytes(png[16..20].try_into().unwrap()), 2 * (2 * 32 + 4));
    assert_eq!(u32::from_be_bytes(png[20..24].try_into().unwrap()), 3 * (32 + 4));
    assert!(viz.join("step-00000300.gif").is_file());
}

#[test]
fn unknown_config_key_is_an_error_naming_it() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("bad.toml");
    std::fs::write(&cfg, "[model]\nnum_slot = 3\n").unwrap();
    let out = pretrain(&cfg, &tmp.path().join("r"), &[]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml") && err.contains("num_slot"), "{err}");
}
