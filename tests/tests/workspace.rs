//! The workspace's binaries: versions, native libraries, the committed OpenAPI document,
//! the GDAL plugin loading into real GDAL tools.

use std::process::Command;

use dsmtiles_tests::{dsmtiles, dsmtiles_bin, gdal_plugin_dir, stderr, stdout, workspace_root};

#[test]
fn version_names_libtorch_gdal_and_proj() {
    let out = dsmtiles(&["--version"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(text.contains(env!("CARGO_PKG_VERSION")), "{text}");
    assert!(text.contains("libtorch 2.11.0"), "{text}");
    assert!(text.contains("GDAL 3.6.2"), "{text}");
    assert!(text.contains("PROJ 9.1"), "{text}");
}

#[test]
fn exactly_one_libproj_and_libtorch_found_through_rpath() {
    let out = Command::new("ldd")
        .arg(dsmtiles_bin())
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .expect("ldd");
    let text = stdout(&out);
    let proj_lines: Vec<&str> = text.lines().filter(|l| l.contains("libproj")).collect();
    assert_eq!(
        proj_lines.len(),
        1,
        "expected one libproj, ldd says:\n{text}"
    );
    assert!(!text.contains("not found"), "unresolved libraries:\n{text}");
    let torch = text
        .lines()
        .find(|l| l.contains("libtorch_cpu.so"))
        .expect("libtorch_cpu linked");
    assert!(
        torch.contains(".venv"),
        "libtorch should come from the project's .venv via rpath: {torch}"
    );
}

#[test]
fn committed_openapi_document_matches_the_code() {
    let out = dsmtiles(&["openapi"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let committed_path = workspace_root().join("openapi/openapi.yaml");
    let committed =
        std::fs::read_to_string(&committed_path).expect("openapi/openapi.yaml is committed");
    assert!(
        committed == stdout(&out),
        "openapi/openapi.yaml is stale: regenerate it with `make openapi` (dsmtiles openapi -o openapi/openapi.yaml)"
    );
}

#[test]
fn gdal_loads_the_dsmtiles_driver_plugin() {
    let out = Command::new("gdalinfo")
        .args(["--format", "DSMTILES"])
        .env("GDAL_DRIVER_PATH", gdal_plugin_dir())
        .output()
        .expect("gdalinfo (gdal-bin)");
    let text = stdout(&out);
    assert!(
        out.status.success(),
        "gdalinfo --format DSMTILES failed:\n{text}{}",
        stderr(&out)
    );
    assert!(text.contains("Short Name: DSMTILES"), "{text}");
    assert!(
        text.contains("DSMTILES:"),
        "connection prefix missing:\n{text}"
    );
}

#[test]
fn unknown_subcommand_is_a_clear_error() {
    let out = dsmtiles(&["frobnicate"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("unrecognized subcommand 'frobnicate'"),
        "{}",
        stderr(&out)
    );
}

/// README: "every subcommand's `--help` explains its options with an example".
#[test]
fn every_subcommand_help_has_an_example_command_line() {
    let top = String::from_utf8_lossy(&dsmtiles(&["--help"]).stdout).into_owned();
    let commands: Vec<&str> = top
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|&c| c != "help")
        .collect();
    assert!(commands.len() >= 9, "{commands:?}");
    for command in commands {
        let out = dsmtiles(&[command, "--help"]);
        assert!(out.status.success(), "{command} --help failed");
        let help = String::from_utf8_lossy(&out.stdout);
        let example_lines = help
            .lines()
            .filter(|l| !l.starts_with("Usage:") && l.contains(&format!("dsmtiles {command}")))
            .count();
        assert!(
            help.contains("Example") && example_lines >= 1,
            "`dsmtiles {command} --help` shows no example:\n{help}"
        );
    }
}
