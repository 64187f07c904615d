//! What ships around the binary: the default `/etc/camd/camd.toml` is a valid hardware
//! configuration, the systemd unit keeps the settings camd relies on, and the Yocto crate
//! list matches `Cargo.lock` exactly (checked here independently of the generator script).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use camd::config::{ConfigFile, Overrides, Settings};
use camd::hw::BackendKind;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

fn read(relative: &str) -> String {
    let path = repo().join(relative);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn shipped_config_is_a_valid_hardware_config_with_realtime_settings() {
    let file = ConfigFile::load(&repo().join("systemd/camd.toml")).unwrap();
    let settings = Settings::resolve(file, Overrides::default()).unwrap();
    assert_eq!(settings.backend, BackendKind::Hw);
    assert_eq!(settings.ports, 4);
    assert_eq!(settings.control, Path::new("/run/camd/control.sock"));
    assert!(settings.hw.regs.is_some());
    assert_eq!(settings.hw.circbuf.len(), 4);
    assert!(settings.realtime.mlockall);
    let priority = settings.realtime.frame_thread.fifo_priority.unwrap();
    // The unit's LimitRTPRIO must allow the configured priority.
    let unit = unit_settings(&read("systemd/camd.service"));
    let limit: u8 = unit["LimitRTPRIO"][0].parse().unwrap();
    assert!(
        priority <= limit,
        "priority {priority} above LimitRTPRIO={limit}"
    );
}

/// `Key=value` lines of a unit file, in order per key (comments and sections dropped).
fn unit_settings(text: &str) -> BTreeMap<String, Vec<String>> {
    let mut map: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for line in text.lines().map(str::trim) {
        if line.starts_with('#') || line.starts_with('[') || line.is_empty() {
            continue;
        }
        if let Some((key, value)) = line.split_once('=') {
            map.entry(key.to_string())
                .or_default()
                .push(value.to_string());
        }
    }
    map
}

#[test]
fn service_unit_keeps_what_camd_relies_on() {
    let unit = unit_settings(&read("systemd/camd.service"));
    let one = |key: &str| -> &str {
        let values = unit.get(key).unwrap_or_else(|| panic!("{key}= missing"));
        values.last().unwrap()
    };
    assert_eq!(one("Type"), "notify");
    assert!(one("WatchdogSec").ends_with('s'));
    assert_eq!(one("Restart"), "on-failure");
    assert_eq!(one("RuntimeDirectory"), "camd");
    assert_eq!(one("User"), "camd");
    assert_eq!(one("ProtectSystem"), "strict");
    assert_eq!(one("NoNewPrivileges"), "yes");
    assert_eq!(one("DevicePolicy"), "closed");
    assert!(unit["DeviceAllow"].iter().any(|d| d.contains("uio")));
    assert_eq!(one("PrivateDevices"), "no");
    assert_eq!(one("RestrictRealtime"), "no");
    assert_eq!(one("LimitMEMLOCK"), "infinity");
    assert_eq!(one("CapabilityBoundingSet"), "");
    assert!(one("ExecStart").contains("--config /etc/camd/camd.toml"));
    let socket = unit_settings(&read("systemd/camd.socket"));
    assert_eq!(
        socket["FileDescriptorName"],
        [camd::service::activation::HTTP_FD_NAME]
    );
}

#[test]
fn yocto_crate_list_matches_cargo_lock_exactly() {
    let lock: toml::Table = toml::from_str(&read("Cargo.lock")).unwrap();
    let packages = lock["package"].as_array().unwrap();
    let mut expected_uris = Vec::new();
    let mut expected_sums = Vec::new();
    for package in packages {
        let source = package.get("source").and_then(|s| s.as_str()).unwrap_or("");
        if !source.contains("crates.io") {
            continue;
        }
        let name = package["name"].as_str().unwrap();
        let version = package["version"].as_str().unwrap();
        let checksum = package["checksum"].as_str().unwrap();
        expected_uris.push(format!(
            "crate://crates.io/{name}/{version};name={name}-{version}"
        ));
        expected_sums.push(format!(
            "SRC_URI[{name}-{version}.sha256sum] = \"{checksum}\""
        ));
    }
    let inc = read("yocto-recipe/camd-crates.inc");
    let uris: Vec<String> = inc
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with("crate://"))
        .map(|l| l.trim_end_matches('\\').trim().to_string())
        .collect();
    let sums: Vec<String> = inc
        .lines()
        .filter(|l| l.starts_with("SRC_URI["))
        .map(str::to_string)
        .collect();
    let hint = "rerun python3 yocto-recipe/gen-crates-inc.py";
    assert_eq!(
        uris, expected_uris,
        "crate URIs differ from Cargo.lock: {hint}"
    );
    assert_eq!(
        sums, expected_sums,
        "checksums differ from Cargo.lock: {hint}"
    );

    let recipe = read("yocto-recipe/camd_git.bb");
    assert!(recipe.contains("require ${BPN}-crates.inc"));
    assert!(recipe.contains("inherit cargo cargo-update-recipe-crates systemd"));
    assert!(recipe.contains("--bin camd"));
    let srcrev = recipe
        .lines()
        .find_map(|l| l.strip_prefix("SRCREV = \""))
        .and_then(|l| l.strip_suffix('"'))
        .expect("SRCREV");
    assert!(
        srcrev.len() == 40 && srcrev.chars().all(|c| c.is_ascii_hexdigit()),
        "SRCREV must pin a commit: {srcrev}"
    );
    for installed in [
        "camd.service",
        "camd.socket",
        "camd.toml",
        "99-camd-uio.rules",
    ] {
        assert!(
            recipe.contains(&format!("${{S}}/systemd/{installed}")),
            "{installed}"
        );
        assert!(
            repo().join("systemd").join(installed).is_file(),
            "{installed}"
        );
    }
}
