//! The documented configuration file, `deploy/isfm.toml`, is the defaults,
//! and documents every key there is: it cannot go stale silently.

use isfm_dataset::ConfigFile;
use isfm_estimator::service::ServiceOptions;
use isfm_estimator::Settings;
use isfm_filter::startup::HandEyeOptions;
use isfm_filter::FilterConfig;
use std::path::Path;

fn documented() -> ConfigFile {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/isfm.toml");
    ConfigFile::read(&path).expect("deploy/isfm.toml reads")
}

#[test]
fn the_documented_file_holds_the_defaults() {
    let f = documented();
    assert_eq!(
        f.section::<FilterConfig>("filter").expect("[filter]"),
        FilterConfig::default()
    );
    assert_eq!(
        f.section::<HandEyeOptions>("startup").expect("[startup]"),
        HandEyeOptions::default()
    );
    assert_eq!(
        f.section::<ServiceOptions>("estimator")
            .expect("[estimator]"),
        ServiceOptions::default()
    );
}

#[test]
fn the_documented_file_has_every_key() {
    let all = Settings::default().effective(
        &FilterConfig::default(),
        &[("estimator", &ServiceOptions::default())],
    );
    let dir = tempfile::tempdir().expect("a temp dir");
    let p = dir.path().join("all.toml");
    std::fs::write(&p, all).expect("written");
    let every = ConfigFile::read(&p).expect("reads").keys();
    let have = documented().keys();
    let missing: Vec<&String> = every.iter().filter(|k| !have.contains(k)).collect();
    assert!(missing.is_empty(), "deploy/isfm.toml lacks {missing:?}");
    assert!(every.len() > 60, "{} keys", every.len());
}
