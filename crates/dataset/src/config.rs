//! The isfm configuration file (`--config FILE`): TOML, one section per
//! part, every key optional (a missing key keeps its default, an unknown
//! one is an error, so that a typo does not pass silently).
//!
//! `deploy/isfm.toml` is the documented file with every key at its
//! default. Each command reads the sections it uses ([`ConfigFile::section`])
//! and writes the configuration it ran with next to its outputs
//! ([`effective`]).

use crate::rows::read_text;
use crate::{Error, Result};
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// The sections a configuration file may have.
pub const SECTIONS: &[&str] = &["filter", "startup", "estimator", "tracker"];

/// A configuration file, parsed.
#[derive(Clone, Debug, Default)]
pub struct ConfigFile {
    path: PathBuf,
    table: toml::Table,
}

impl ConfigFile {
    /// Reads and parses `path`; fails with the file and the reason when it
    /// is missing, is not TOML, or has a section isfm does not know.
    pub fn read(path: &Path) -> Result<ConfigFile> {
        let text = read_text(path)?;
        let table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| Error::invalid(path, format!("not TOML: {e}")))?;
        if let Some(k) = table.keys().find(|k| !SECTIONS.contains(&k.as_str())) {
            return Err(Error::invalid(
                path,
                format!(
                    "unknown section [{k}] (known: {})",
                    SECTIONS
                        .iter()
                        .map(|s| format!("[{s}]"))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        }
        Ok(ConfigFile {
            path: path.to_owned(),
            table,
        })
    }

    /// The file, or the empty configuration without one.
    pub fn read_optional(path: Option<&Path>) -> Result<ConfigFile> {
        path.map_or_else(|| Ok(ConfigFile::default()), ConfigFile::read)
    }

    /// Section `name` as a `T`: `T`'s defaults where the file is silent,
    /// `T::default()` without the section. Fails with the file, the
    /// section and the key at fault.
    pub fn section<T: DeserializeOwned + Default>(&self, name: &str) -> Result<T> {
        match self.table.get(name) {
            None => Ok(T::default()),
            Some(v) => v.clone().try_into().map_err(|e: toml::de::Error| {
                // The deserialiser names the field but not the table under
                // `name` it is in: find where the file sets it.
                let field = e
                    .message()
                    .strip_prefix("unknown field `")
                    .and_then(|m| m.split('`').next());
                let at: Vec<String> = field.map_or_else(Vec::new, |f| {
                    self.keys()
                        .into_iter()
                        .filter(|k| {
                            k.starts_with(&format!("{name}.")) && k.rsplit('.').next() == Some(f)
                        })
                        .collect()
                });
                let at = if at.is_empty() {
                    String::new()
                } else {
                    format!(" (at {})", at.join(", "))
                };
                Error::invalid(&self.path, format!("[{name}]: {}{at}", e.message()))
            }),
        }
    }

    /// Whether the file sets the key at `dotted` (`"filter.imu"`, say).
    pub fn sets(&self, dotted: &str) -> bool {
        let mut at = Some(&self.table);
        let mut parts = dotted.split('.').peekable();
        while let Some(p) = parts.next() {
            let Some(v) = at.and_then(|t| t.get(p)) else {
                return false;
            };
            if parts.peek().is_none() {
                return true;
            }
            at = v.as_table();
        }
        false
    }

    /// Every key the file sets, dotted (`"filter.camera.chi2_gate"`).
    pub fn keys(&self) -> Vec<String> {
        fn walk(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
            for (k, v) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                match v.as_table() {
                    Some(sub) => walk(sub, &key, out),
                    None => out.push(key),
                }
            }
        }
        let mut out = Vec::new();
        walk(&self.table, "", &mut out);
        out
    }

    /// The file read, if any.
    pub fn path(&self) -> Option<&Path> {
        (!self.path.as_os_str().is_empty()).then_some(self.path.as_path())
    }
}

/// A configuration file's text holding these sections, in order (the
/// configuration a run used, written next to its outputs).
pub fn effective(sections: &[(&str, &dyn ErasedSection)]) -> String {
    let mut out =
        String::from("# The configuration this run used (isfm --config reads it back).\n");
    for (name, value) in sections {
        let mut t = toml::Table::new();
        t.insert((*name).to_owned(), value.to_toml());
        // Serialising a table of tables cannot fail; an empty one would
        // only leave the section out.
        if let Ok(s) = toml::to_string(&t) {
            out.push('\n');
            out.push_str(&s);
        }
    }
    out
}

/// A section value of any type, for [`effective`].
pub trait ErasedSection {
    /// The value as TOML.
    fn to_toml(&self) -> toml::Value;
}

impl<T: Serialize> ErasedSection for T {
    fn to_toml(&self) -> toml::Value {
        toml::Value::try_from(self).unwrap_or_else(|_| toml::Value::Table(toml::Table::new()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Part {
        a: f64,
        b: u32,
    }

    fn file(text: &str) -> Result<ConfigFile> {
        let dir = tempfile::tempdir().expect("a temp dir");
        let p = dir.path().join("isfm.toml");
        std::fs::write(&p, text).expect("written");
        ConfigFile::read(&p)
    }

    #[test]
    fn a_section_fills_what_it_does_not_say_from_the_defaults() {
        let f = file("[filter]\na = 2.5\n").expect("parses");
        assert_eq!(f.section::<Part>("filter").unwrap(), Part { a: 2.5, b: 0 });
        assert_eq!(f.section::<Part>("startup").unwrap(), Part::default());
        assert!(f.sets("filter.a") && !f.sets("filter.b") && !f.sets("startup"));
    }

    #[test]
    fn typos_and_bad_values_name_the_file_section_and_key() {
        let e = file("[filter]\nc = 1\n")
            .unwrap()
            .section::<Part>("filter")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("isfm.toml") && e.contains("[filter]") && e.contains('c'),
            "{e}"
        );
        // A key of a nested table is named where the file sets it.
        #[derive(Debug, Default, serde::Deserialize)]
        #[serde(default, deny_unknown_fields)]
        struct Outer {
            inner: Part,
        }
        let e = file("[filter.inner]\nc = 1\n")
            .unwrap()
            .section::<Outer>("filter")
            .unwrap_err()
            .to_string();
        assert!(e.contains("(at filter.inner.c)"), "{e}");
        let e = file("[filter]\nb = -1\n")
            .unwrap()
            .section::<Part>("filter")
            .unwrap_err()
            .to_string();
        assert!(e.contains("[filter]"), "{e}");
        let e = file("[filtre]\n").unwrap_err().to_string();
        assert!(e.contains("unknown section [filtre]"), "{e}");
        let e = file("[filter\n").unwrap_err().to_string();
        assert!(e.contains("not TOML"), "{e}");
    }

    #[test]
    fn the_effective_configuration_reads_back() {
        let p = Part { a: 0.25, b: 7 };
        let text = effective(&[("filter", &p)]);
        let dir = tempfile::tempdir().expect("a temp dir");
        let path = dir.path().join("config.toml");
        std::fs::write(&path, text).expect("written");
        let f = ConfigFile::read(&path).expect("reads back");
        assert_eq!(f.section::<Part>("filter").unwrap(), p);
    }
}
