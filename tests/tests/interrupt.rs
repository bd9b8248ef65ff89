//! Ctrl-C (SIGINT) or SIGTERM in the middle of a run: the process exits with status 130 and
//! leaves none of what it was writing behind.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use dsmtiles_tests::{dsmtiles_bin, simulate_scene, stderr};

/// The first entry of `dir` whose name starts with `prefix`, waited for up to a minute.
fn wait_for_entry(dir: &Path, prefix: &str, child: &mut Child) -> PathBuf {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let found = std::fs::read_dir(dir).ok().and_then(|entries| {
            entries
                .flatten()
                .find(|e| e.file_name().to_string_lossy().starts_with(prefix))
        });
        if let Some(entry) = found {
            return entry.path();
        }
        if let Ok(Some(status)) = child.try_wait() {
            panic!(
                "the run ended ({status}) before writing {prefix}* in {}",
                dir.display()
            );
        }
        assert!(
            Instant::now() < deadline,
            "no {prefix}* in {}",
            dir.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Sends `signal` to the child and returns its exit code and standard error.
fn interrupt(child: Child, signal: &str) -> (Option<i32>, String) {
    let status = Command::new("kill")
        .args([&format!("-{signal}"), &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(status.success());
    let out = child.wait_with_output().expect("wait for dsmtiles");
    (out.status.code(), stderr(&out))
}

fn spawn(args: &[&str]) -> Child {
    Command::new(dsmtiles_bin())
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn dsmtiles")
}

#[test]
fn an_interrupted_dsm_leaves_no_partial_output() {
    let dir = tempfile::tempdir().unwrap();
    let scene = simulate_scene(
        dir.path(),
        &["--size", "768", "--views", "3", "--seed", "2"],
    );
    let out_dir = dir.path().join("out");
    std::fs::create_dir(&out_dir).unwrap();
    let views: Vec<String> = (0..3)
        .map(|k| scene.join(format!("view_{k:02}.tif")).display().to_string())
        .collect();
    let output = out_dir.join("dsm.tif");
    let mut args: Vec<&str> = vec!["dsm"];
    args.extend(views.iter().map(String::as_str));
    args.extend(["--roi", "0,0,768,768", "--tile-size", "128", "-o"]);
    args.push(output.to_str().unwrap());
    let mut child = spawn(&args);
    let staging = wait_for_entry(&out_dir, ".dsmtiles-dsm-", &mut child);
    let (code, err) = interrupt(child, "INT");
    assert_eq!(code, Some(130), "{err}");
    assert!(
        err.contains("interrupted: removed the partial output"),
        "{err}"
    );
    assert!(!staging.exists(), "{} left behind", staging.display());
    let left: Vec<_> = std::fs::read_dir(&out_dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    assert!(left.is_empty(), "left in the output folder: {left:?}");
}

#[test]
fn a_terminated_sim_removes_the_scene_folder_it_created() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("new_scene");
    let mut child = spawn(&["sim", "--out", scene.to_str().unwrap(), "--size", "1024"]);
    let deadline = Instant::now() + Duration::from_secs(60);
    while !scene.is_dir() {
        assert!(
            Instant::now() < deadline,
            "sim never created {}",
            scene.display()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    wait_for_entry(&scene, ".sim-staging-", &mut child);
    let (code, err) = interrupt(child, "TERM");
    assert_eq!(code, Some(130), "{err}");
    assert!(!scene.exists(), "{} left behind", scene.display());
}
