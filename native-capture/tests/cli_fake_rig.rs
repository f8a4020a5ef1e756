//! The `lamina` binary end to end on a rig of Aravis fake cameras (`fake:SERIAL`) and the
//! simulated LED controller (`"led_port": "sim"`): no hardware.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

fn lamina() -> Command {
    Command::new(env!("CARGO_BIN_EXE_lamina"))
}

fn tempdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("lamina-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Two fake cameras (512 × 512, Aravis's fake pattern), two lights, simulated LEDs.
fn write_rig(dir: &Path, tag: &str) -> PathBuf {
    let cam = |id: &str, side: &str, w2c: &str, serial: &str| {
        format!(
            r#"{{ "id": "{id}", "side": "{side}", "width": 512, "height": 512,
               "fx": 1100.0, "fy": 1100.0, "cx": 255.5, "cy": 255.5,
               "distortion": [0.0, 0.0, 0.0, 0.0, 0.0], "world_to_camera": {w2c},
               "device": "fake:{serial}" }}"#
        )
    };
    let rig = format!(
        r#"{{ "format": "lamina-bundle", "version": 1, "units": "mm",
  "object_plane": {{ "min": [-50.0, -55.0], "max": [50.0, 55.0] }},
  "led_port": "sim",
  "exposure": {{ "start_us": 20000, "min_us": 100, "settle_ms": 0 }},
  "cameras": [ {}, {} ],
  "lights": [
    {{ "id": "f0", "side": "front", "position": [0.0, 80.0, 200.0], "axis": [0.0, -0.37, -0.93],
       "radius": 3.0, "intensity": [1.0, 1.0, 1.0], "led_channel": 0 }},
    {{ "id": "b0", "side": "back", "position": [0.0, 0.0, -200.0], "axis": [0.0, 0.0, 1.0],
       "radius": 3.0, "intensity": [1.0, 1.0, 1.0], "led_channel": 1 }} ] }}"#,
        cam(
            "front0",
            "front",
            "[[1,0,0,0],[0,-1,0,0],[0,0,-1,250],[0,0,0,1]]",
            &format!("{tag}F")
        ),
        cam(
            "back0",
            "back",
            "[[1,0,0,0],[0,1,0,0],[0,0,1,250],[0,0,0,1]]",
            &format!("{tag}B")
        ),
    );
    let p = dir.join("rig.json");
    std::fs::write(&p, rig).unwrap();
    p
}

#[test]
fn capture_no_process_then_mask_on_the_capture_folder() {
    let dir = tempdir("capture");
    let rig = write_rig(&dir, "CLI");
    let out = dir.join("leaf.lamina");
    let st = lamina()
        .args(["capture", "--rig"])
        .arg(&rig)
        .arg("--out")
        .arg(&out)
        .arg("--no-process")
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let cap = dir.join("leaf.lamina.capture");
    for pair in ["front0_f0", "front0_b0", "back0_f0", "back0_b0"] {
        assert!(
            cap.join("raw").join(pair).join("series.json").is_file(),
            "{pair}"
        );
    }
    assert!(cap.join("raw/front0.dark/series.json").is_file());
    let st = lamina()
        .arg("mask")
        .arg(&cap)
        .args(["--light", "b0", "--light", "f0"])
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    assert!(cap.join("masks/front0.png").is_file() && cap.join("masks/back0.png").is_file());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_rig_is_one_clear_line() {
    let dir = tempdir("badrig");
    let rig = dir.join("rig.json");
    std::fs::write(&rig, r#"{ "format": "lamina-bundle", "version": 1 }"#).unwrap();
    let st = lamina()
        .args(["capture", "--rig"])
        .arg(&rig)
        .args(["--out", "/nonexistent/x.lamina"])
        .output()
        .unwrap();
    assert!(!st.status.success());
    let err = String::from_utf8_lossy(&st.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("rig.json") && err.contains("units"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The whole `capture` → `process` → `validate` path of issue 8's "done means".
#[test]
fn capture_process_validate_with_fake_cameras_and_sim_leds() {
    let dir = tempdir("validate");
    let rig = write_rig(&dir, "VAL");
    let out = dir.join("leaf.lamina");
    let st = lamina()
        .args(["capture", "--rig"])
        .arg(&rig)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let st = lamina().arg("validate").arg(&out).output().unwrap();
    assert!(
        st.status.success(),
        "{}{}",
        String::from_utf8_lossy(&st.stdout),
        String::from_utf8_lossy(&st.stderr)
    );
    // Reprocessing from the capture folder writes an equivalent folder bundle.
    let st = lamina()
        .arg("process")
        .arg(dir.join("leaf.lamina.capture"))
        .arg("--out")
        .arg(dir.join("leaf2"))
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let st = lamina()
        .arg("validate")
        .arg(dir.join("leaf2"))
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stdout)
    );
    let _ = std::fs::remove_dir_all(&dir);
}
