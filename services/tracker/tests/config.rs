//! The tracker's section of the documented configuration file,
//! `deploy/isfm.toml`, is the defaults and has every key, and a bad value
//! in it is refused with the key named.

use isfm_dataset::ConfigFile;
use isfm_tracker::KltConfig;
use std::path::Path;

fn documented() -> ConfigFile {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/isfm.toml");
    ConfigFile::read(&path).expect("deploy/isfm.toml reads")
}

#[test]
fn the_documented_tracker_section_is_the_defaults_with_every_key() {
    let f = documented();
    assert_eq!(
        f.section::<KltConfig>("tracker").expect("[tracker]"),
        KltConfig::default()
    );
    let all = isfm_dataset::config::effective(&[("tracker", &KltConfig::default())]);
    let dir = tempfile::tempdir().expect("a temp dir");
    let p = dir.path().join("all.toml");
    std::fs::write(&p, all).expect("written");
    let every = ConfigFile::read(&p).expect("reads").keys();
    let have = f.keys();
    let missing: Vec<&String> = every.iter().filter(|k| !have.contains(k)).collect();
    assert!(missing.is_empty(), "deploy/isfm.toml lacks {missing:?}");
    assert!(every.len() > 25, "{} keys", every.len());
}

#[test]
fn a_tracker_section_sets_what_it_names_and_refuses_typos() {
    let dir = tempfile::tempdir().expect("a temp dir");
    let p = dir.path().join("t.toml");
    std::fs::write(
        &p,
        "[tracker]\nwindow_px = 15\nequalize = \"clahe\"\ndetection = \"cells\"\n",
    )
    .expect("written");
    let c: KltConfig = ConfigFile::read(&p)
        .expect("reads")
        .section("tracker")
        .expect("parses");
    assert_eq!(c.window_px, 15);
    assert_eq!(c.equalize, isfm_tracker::Equalize::Clahe);
    assert_eq!(c.detection, isfm_tracker::Detection::Cells);
    assert_eq!(c.target_features, KltConfig::default().target_features);
    std::fs::write(&p, "[tracker]\nwindow = 15\n").expect("written");
    let e = ConfigFile::read(&p)
        .expect("reads")
        .section::<KltConfig>("tracker")
        .expect_err("a typo is refused");
    assert!(e.to_string().contains("window"), "{e}");
    std::fs::write(&p, "[tracker]\nequalize = \"histogram\"\n").expect("written");
    assert!(ConfigFile::read(&p)
        .expect("reads")
        .section::<KltConfig>("tracker")
        .is_err());
}
