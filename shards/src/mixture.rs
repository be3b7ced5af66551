//! Dataset mixtures (`configs/mixtures/*.toml`): which datasets a run samples from and how often.
//!
//! Two modes, as in Octo/OpenVLA (rlds-formats.md §4): `plain` (p ∝ weight) and `balance`
//! (p ∝ weight × transitions, their `balance_weights=True`). Names are manifest dataset names or adapter
//! family aliases (`droid` → `droid_101` / `r2d2_faceblur`, `bridge` → `bridge_dataset`, `fractal` →
//! `fractal20220817_data`); an exact dataset name always wins over an alias.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::manifest::Manifest;

/// Family aliases: alias → dataset names it may stand for (only those present in the roots count).
pub const ALIASES: &[(&str, &[&str])] = &[
    ("droid", &["droid_101", "r2d2_faceblur", "droid_100", "droid"]),
    ("bridge", &["bridge_dataset", "bridge_orig", "bridge"]),
    ("fractal", &["fractal20220817_data", "rt_1", "fractal"]),
];

/// How weights become probabilities.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// p ∝ weight.
    #[default]
    Plain,
    /// p ∝ weight × transitions (frames), Octo/OpenVLA `balance_weights`.
    Balance,
}

/// One dataset entry of a mixture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MixtureItem {
    /// Non-negative weight (0 leaves the dataset out).
    pub weight: f64,
}

/// A mixture file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mixture {
    /// Name for logs (defaults to the file stem).
    #[serde(default)]
    pub name: String,
    /// `plain` or `balance`.
    #[serde(default)]
    pub mode: Mode,
    /// Datasets by manifest name or family alias.
    pub datasets: BTreeMap<String, MixtureItem>,
}

/// A dataset's share of the stream.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DatasetShare {
    /// Manifest dataset name.
    pub dataset: String,
    /// The mixture entry it came from (name or alias).
    pub entry: String,
    pub weight: f64,
    /// Frames (= transitions) over all roots.
    pub frames: u64,
    /// Sampling probability; shares sum to 1.
    pub probability: f64,
}

impl Mixture {
    /// Reads a mixture TOML file.
    pub fn load(path: impl AsRef<Path>) -> Result<Mixture> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path.display(), e))?;
        let mut m = Self::from_toml(&path.display().to_string(), &text)?;
        if m.name.is_empty() {
            m.name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        }
        Ok(m)
    }

    /// Parses mixture TOML; `origin` names it in errors.
    pub fn from_toml(origin: &str, text: &str) -> Result<Mixture> {
        let m: Mixture = toml::from_str(text).map_err(|e| Error::Mixture { path: origin.to_string(), reason: e.to_string() })?;
        for (name, item) in &m.datasets {
            if !(item.weight.is_finite() && item.weight >= 0.0) {
                return Err(Error::Mixture { path: origin.to_string(), reason: format!("datasets.{name}.weight must be finite and ≥ 0, got {}", item.weight) });
            }
        }
        if m.datasets.is_empty() {
            return Err(Error::Mixture { path: origin.to_string(), reason: "no datasets".into() });
        }
        Ok(m)
    }

    /// The default mixture of some roots: every dataset at its manifest `weight`, plain mode.
    pub fn from_manifests(manifests: &[&Manifest]) -> Mixture {
        let mut datasets = BTreeMap::new();
        for m in manifests {
            for (name, d) in &m.datasets {
                datasets.insert(name.clone(), MixtureItem { weight: d.weight });
            }
        }
        Mixture { name: "manifest weights".into(), mode: Mode::Plain, datasets }
    }

    /// Per-dataset sampling probabilities over the datasets of `manifests` (frames summed over roots),
    /// sorted by dataset name. Deterministic: a pure function of the mixture and the manifests.
    pub fn probabilities(&self, manifests: &[&Manifest]) -> Result<Vec<DatasetShare>> {
        let err = |reason: String| Error::Mixture { path: self.name.clone(), reason };
        let mut frames: BTreeMap<&str, u64> = BTreeMap::new();
        for m in manifests {
            for (name, d) in &m.datasets {
                *frames.entry(name.as_str()).or_default() += d.frames;
            }
        }
        let known = || {
            let names: Vec<&str> = frames.keys().copied().collect();
            format!("datasets in the shard roots: [{}]; aliases: {}", names.join(", "), ALIASES.iter().map(|(a, _)| *a).collect::<Vec<_>>().join(", "))
        };
        let mut shares: BTreeMap<&str, DatasetShare> = BTreeMap::new();
        for (entry, item) in &self.datasets {
            let dataset = resolve(entry, &frames).map_err(|why| err(format!("`{entry}` {why}; {}", known())))?;
            if let Some(prev) = shares.get(dataset) {
                return Err(err(format!("`{entry}` and `{}` both name dataset `{dataset}`", prev.entry)));
            }
            let n = frames.get(dataset).copied().unwrap_or(0);
            shares.insert(dataset, DatasetShare { dataset: dataset.to_string(), entry: entry.clone(), weight: item.weight, frames: n, probability: 0.0 });
        }
        let mass = |s: &DatasetShare| match self.mode {
            Mode::Plain => s.weight,
            Mode::Balance => s.weight * s.frames as f64,
        };
        let total: f64 = shares.values().map(mass).sum();
        if !(total > 0.0 && total.is_finite()) {
            return Err(err("all weights (× frames in balance mode) are zero".into()));
        }
        Ok(shares
            .into_values()
            .map(|mut s| {
                s.probability = mass(&s) / total;
                s
            })
            .collect())
    }
}

/// An exact dataset name, else the one present dataset of the alias' family.
fn resolve<'a>(entry: &str, present: &BTreeMap<&'a str, u64>) -> std::result::Result<&'a str, String> {
    if let Some((name, _)) = present.get_key_value(entry) {
        return Ok(name);
    }
    let Some((_, family)) = ALIASES.iter().find(|(alias, _)| *alias == entry) else {
        return Err("matches no dataset".into());
    };
    let hits: Vec<&'a str> = present.keys().copied().filter(|n| family.contains(n)).collect();
    match hits.as_slice() {
        [one] => Ok(one),
        [] => Err(format!("(alias of {family:?}) matches no dataset")),
        many => Err(format!("(alias) is ambiguous: matches {many:?}; name one of them")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::manifest::tests::{dataset, shard};

    fn roots() -> Manifest {
        let mut m = Manifest::new();
        for (name, frames) in [("droid_101", 300u64), ("bridge_dataset", 100), ("fractal20220817_data", 50)] {
            let one = Manifest::single(name, dataset("x"), shard(&format!("{name}/train/a.parquet"), 0, &[frames]));
            m.absorb(one, name).unwrap();
        }
        m
    }

    fn probs(text: &str, m: &Manifest) -> Vec<(String, f64)> {
        Mixture::from_toml("t.toml", text).unwrap().probabilities(&[m]).unwrap().into_iter().map(|s| (s.dataset, s.probability)).collect()
    }

    #[test]
    fn plain_and_balance_modes() {
        let m = roots();
        let plain = probs("[datasets.droid]\nweight = 1.0\n[datasets.bridge]\nweight = 3.0\n", &m);
        assert_eq!(plain, vec![("bridge_dataset".into(), 0.75), ("droid_101".into(), 0.25)]);
        // balance: 1×300, 3×100, 2×50 → 300 : 300 : 100
        let bal = probs("mode = \"balance\"\n[datasets.droid]\nweight = 1\n[datasets.bridge_dataset]\nweight = 3\n[datasets.fractal]\nweight = 2\n", &m);
        let expect = [("bridge_dataset", 300.0 / 700.0), ("droid_101", 300.0 / 700.0), ("fractal20220817_data", 100.0 / 700.0)];
        assert_eq!(bal.len(), 3);
        for ((name, p), (en, ep)) in bal.iter().zip(expect) {
            assert_eq!(name, en);
            assert!((p - ep).abs() < 1e-12, "{name}: {p} vs {ep}");
        }
    }

    #[test]
    fn unknown_and_ambiguous_names_are_errors() {
        let m = roots();
        let e = Mixture::from_toml("t.toml", "[datasets.kuka]\nweight = 1\n").unwrap().probabilities(&[&m]).unwrap_err().to_string();
        assert!(e.contains("`kuka` matches no dataset; datasets in the shard roots: [bridge_dataset, droid_101, fractal20220817_data]"), "{e}");
        let mut two = roots();
        two.absorb(Manifest::single("r2d2_faceblur", dataset("droid"), shard("r/a.parquet", 0, &[5])), "r").unwrap();
        let e = Mixture::from_toml("t.toml", "[datasets.droid]\nweight = 1\n").unwrap().probabilities(&[&two]).unwrap_err().to_string();
        assert!(e.contains("ambiguous"), "{e}");
        let e = Mixture::from_toml("t.toml", "[datasets.droid]\nweight = 1\n[datasets.droid_101]\nweight = 2\n").unwrap().probabilities(&[&m]).unwrap_err().to_string();
        assert!(e.contains("both name dataset `droid_101`"), "{e}");
        assert!(Mixture::from_toml("t.toml", "[datasets.droid]\nweight = -1\n").is_err());
        assert!(Mixture::from_toml("t.toml", "[datasets.droid]\nweight = 1\nextra = 2\n").unwrap_err().to_string().contains("unknown field"));
    }

    #[test]
    fn shipped_dinosaur_rob_mixture_resolves() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/mixtures/dinosaur_rob.toml");
        let mix = Mixture::load(path).unwrap();
        assert_eq!((mix.name.as_str(), mix.mode), ("dinosaur_rob", Mode::Balance));
        let shares = mix.probabilities(&[&roots()]).unwrap();
        let total: f64 = shares.iter().map(|s| s.probability).sum();
        assert!((total - 1.0).abs() < 1e-12);
        assert_eq!(shares.len(), 3);
    }
}
