//! Dataset adapters: a decoded RLDS episode → the common [`Episode`] (docs/shards.md "Standardization").
//!
//! Each RLDS adapter is a small recipe (which keys make the 7-D action and the state, where the
//! instruction is, the fps); everything else is generic: cameras are the `steps/observation/*` Image
//! features, `<camera>_instance_mask` images become masks, and every other feature is kept as an extra
//! column under its RLDS name.

pub mod images;

use spotlight_shards::schema::{IMAGE_PREFIX, MASK_PREFIX, STANDARD_COLUMNS};
use spotlight_shards::{Camera, Episode, Feature, ImageFormat, Scope, Values};

use crate::error::{decode_bail, DecodeError, Error, Result};
use crate::tfds::{Data, Dtype, FeaturesSpec, Leaf, LeafKind, RawEpisode};

/// Which standardization to apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AdapterKind {
    Droid,
    Bridge,
    BridgeOxe,
    Fractal,
    Images,
}

/// Suffix of a per-camera ground-truth mask feature (`steps/observation/<camera>_instance_mask`).
pub const MASK_SUFFIX: &str = "_instance_mask";

impl AdapterKind {
    pub const ALL: [AdapterKind; 5] = [Self::Droid, Self::Bridge, Self::BridgeOxe, Self::Fractal, Self::Images];

    pub fn name(self) -> &'static str {
        match self {
            Self::Droid => "droid",
            Self::Bridge => "bridge",
            Self::BridgeOxe => "bridge_oxe",
            Self::Fractal => "fractal",
            Self::Images => "images",
        }
    }

    pub fn parse(name: &str) -> Result<Self> {
        Self::ALL.into_iter().find(|a| a.name() == name).ok_or_else(|| {
            let names: Vec<_> = Self::ALL.iter().map(|a| a.name()).collect();
            Error::Config(format!("unknown adapter `{name}` (known: {})", names.join(", ")))
        })
    }

    /// The adapter for a `dataset_info.json` name (the builder name, not the directory name).
    pub fn for_dataset(name: &str) -> Option<Self> {
        Some(match name {
            // DROID 1.0.0 and droid_100 are built as `r2d2_faceblur`; 1.0.1 as `droid_101`.
            "r2d2_faceblur" | "droid_101" | "droid" | "droid_100" => Self::Droid,
            "bridge_dataset" | "bridge_orig" => Self::Bridge,
            "bridge" => Self::BridgeOxe,
            "fractal20220817_data" => Self::Fractal,
            _ => return None,
        })
    }

    pub fn fps(self) -> f32 {
        match self {
            Self::Droid => 15.0,
            Self::Bridge | Self::BridgeOxe => 5.0,
            Self::Fractal => 3.0,
            Self::Images => 1.0,
        }
    }

    fn recipe(self) -> Option<Recipe> {
        use Transform::*;
        Some(match self {
            Self::Droid => Recipe {
                instruction: "language_instruction",
                action: &[("action_dict/cartesian_velocity", 6, Identity), ("action_dict/gripper_position", 1, OneMinus)],
                state: &[("observation/cartesian_position", 6), ("observation/gripper_position", 1)],
            },
            Self::Bridge => Recipe { instruction: "language_instruction", action: &[("action", 7, Identity)], state: &[("observation/state", 7)] },
            Self::BridgeOxe => Recipe {
                instruction: "observation/natural_language_instruction",
                action: &[("action/world_vector", 3, Identity), ("action/rotation_delta", 3, Identity), ("action/open_gripper", 1, Identity)],
                state: &[("observation/state", 7)],
            },
            Self::Fractal => Recipe {
                instruction: "observation/natural_language_instruction",
                action: &[("action/world_vector", 3, Identity), ("action/rotation_delta", 3, Identity), ("action/gripper_closedness_action", 1, Rel2Abs)],
                state: &[("observation/base_pose_tool_reached", 7), ("observation/gripper_closed", 1)],
            },
            Self::Images => return None,
        })
    }
}

/// How a per-step source block becomes part of the action.
#[derive(Debug, Clone, Copy)]
enum Transform {
    Identity,
    /// DROID: gripper position (1 = closed) → 1 − x (1 = open).
    OneMinus,
    /// RT-1: relative gripper command (+1 close, −1 open) → absolute (1 open, 0 closed).
    Rel2Abs,
}

/// Keys are relative to the steps feature (`steps/`).
struct Recipe {
    instruction: &'static str,
    /// (key, values per step, transform), concatenated in order into the 7-D action.
    action: &'static [(&'static str, usize, Transform)],
    /// (key, values per step), concatenated into the state.
    state: &'static [(&'static str, usize)],
}

/// An adapter bound to one dataset's features.json (keys checked once, up front).
#[derive(Debug, Clone)]
pub struct Adapter {
    pub kind: AdapterKind,
    pub dataset: String,
    steps: String,
    /// Cameras written (after `--cameras`), sorted.
    cameras: Vec<String>,
    /// Every camera the source has (consumed even when not written).
    all_cameras: Vec<String>,
    instruction: String,
    action: Vec<(String, usize, Transform)>,
    state: Vec<(String, usize)>,
}

impl Adapter {
    /// Checks that `spec` has what the adapter needs; `file` names features.json in errors.
    pub fn new(kind: AdapterKind, dataset: &str, spec: &FeaturesSpec, file: &str, cameras: Option<&[String]>) -> Result<Self> {
        let recipe = kind.recipe().ok_or_else(|| Error::Config(format!("adapter `{}` does not read RLDS datasets", kind.name())))?;
        let steps = spec.steps.clone();
        let key = |k: &str| format!("{steps}/{k}");
        let need_numeric = |k: &str, width: usize| -> Result<()> {
            let leaf = spec.leaf(k).filter(|l| l.per_step).ok_or_else(|| {
                Error::metadata(file, format!("adapter `{}` needs per-step `{k}` (float[{width}]), which is not declared", kind.name()))
            })?;
            let numeric = matches!(leaf.kind, LeafKind::Tensor { dtype, .. } if dtype != Dtype::Str);
            if !numeric || leaf.elements() != Some(width) {
                return Err(Error::metadata(file, format!("adapter `{}` needs `{k}` with {width} numbers per step, features.json declares {}", kind.name(), leaf.describe())));
            }
            Ok(())
        };
        let action: Vec<_> = recipe.action.iter().map(|&(k, w, t)| (key(k), w, t)).collect();
        let state: Vec<_> = recipe.state.iter().map(|&(k, w)| (key(k), w)).collect();
        for (k, w, _) in &action {
            need_numeric(k, *w)?;
        }
        for (k, w) in &state {
            need_numeric(k, *w)?;
        }
        let instruction = key(recipe.instruction);
        match spec.leaf(&instruction) {
            Some(l) if l.per_step && matches!(l.kind, LeafKind::Text | LeafKind::Tensor { dtype: Dtype::Str, .. }) && l.elements() == Some(1) => {}
            Some(l) => return Err(Error::metadata(file, format!("adapter `{}` needs `{instruction}` as per-step text, features.json declares {}", kind.name(), l.describe()))),
            None => return Err(Error::metadata(file, format!("adapter `{}` needs per-step `{instruction}`, which is not declared", kind.name()))),
        }
        let all_cameras = camera_names(spec);
        let cameras = select_cameras(&all_cameras, cameras)?;
        if cameras.is_empty() {
            return Err(Error::metadata(file, format!("no camera: no Image feature under `{steps}/observation/`")));
        }
        Ok(Adapter { kind, dataset: dataset.to_string(), steps, cameras, all_cameras, instruction, action, state })
    }

    pub fn cameras(&self) -> &[String] {
        &self.cameras
    }

    pub fn state_dim(&self) -> usize {
        self.state.iter().map(|(_, w)| w).sum()
    }

    fn camera_key(&self, cam: &str) -> String {
        format!("{}/observation/{cam}", self.steps)
    }

    /// Builds the episode. `raw` has passed the shape checks of [`RawEpisode::decode`].
    pub fn episode(&self, mut raw: RawEpisode, episode_index: u64) -> std::result::Result<Episode, DecodeError> {
        let t = raw.t;
        let mut action = vec![0f32; t * 7];
        let mut col = 0;
        for (key, w, tr) in &self.action {
            let mut v = raw.floats(key, *w)?;
            match tr {
                Transform::Identity => {}
                Transform::OneMinus => v.iter_mut().for_each(|x| *x = 1.0 - *x),
                Transform::Rel2Abs => v = rel2abs_gripper(&v),
            }
            interleave(&mut action, 7, col, &v, *w);
            col += w;
        }
        let dim = self.state_dim();
        let mut state = vec![0f32; t * dim];
        let mut col = 0;
        for (key, w) in &self.state {
            interleave(&mut state, dim, col, &raw.floats(key, *w)?, *w);
            col += w;
        }
        let task = match raw.fields.remove(&self.instruction) {
            Some((_, Data::Bytes(v))) => v
                .iter()
                .enumerate()
                .map(|(i, b)| String::from_utf8(b.to_vec()).map_err(|_| DecodeError(format!("key `{}` step {i}: instruction is not UTF-8", self.instruction))))
                .collect::<std::result::Result<Vec<_>, _>>()?,
            _ => decode_bail!("key `{}`: expected text", self.instruction),
        };
        let mut cameras = Vec::new();
        let mut masks = Vec::new();
        for cam in &self.all_cameras {
            let key = self.camera_key(cam);
            let frames = take_frames(&mut raw, &key)?;
            let mask = take_frames(&mut raw, &format!("{key}{MASK_SUFFIX}")).ok();
            if self.cameras.contains(cam) {
                cameras.push(Camera { name: cam.clone(), frames });
                if let Some(frames) = mask {
                    masks.push(Camera { name: cam.clone(), frames });
                }
            }
        }
        let extra = extras(raw, &self.steps);
        Ok(Episode { dataset: self.dataset.clone(), episode_index, fps: self.kind.fps(), task, action, state, state_dim: dim, cameras, masks, extra })
    }
}

/// Cameras: per-step images directly under `<steps>/observation/`, masks excluded; sorted.
fn camera_names(spec: &FeaturesSpec) -> Vec<String> {
    let prefix = format!("{}/observation/", spec.steps);
    spec.leaves
        .iter()
        .filter(|l| l.per_step && matches!(l.kind, LeafKind::Image { .. }))
        .filter_map(|l| l.key.strip_prefix(&prefix))
        .filter(|name| !name.contains('/') && !name.ends_with(MASK_SUFFIX))
        .map(str::to_string)
        .collect()
}

pub(crate) fn select_cameras(all: &[String], wanted: Option<&[String]>) -> Result<Vec<String>> {
    let Some(wanted) = wanted else { return Ok(all.to_vec()) };
    for w in wanted {
        if !all.contains(w) {
            return Err(Error::Config(format!("camera `{w}` not in this dataset (cameras: {})", all.join(", "))));
        }
    }
    Ok(all.iter().filter(|c| wanted.contains(c)).cloned().collect())
}

/// Removes an image key's frames, checking each is a JPEG or PNG.
fn take_frames(raw: &mut RawEpisode, key: &str) -> std::result::Result<Vec<bytes::Bytes>, DecodeError> {
    match raw.fields.remove(key) {
        Some((_, Data::Bytes(frames))) => {
            for (i, f) in frames.iter().enumerate() {
                if ImageFormat::sniff(f).is_none() {
                    let head: Vec<String> = f.iter().take(4).map(|b| format!("{b:02x}")).collect();
                    decode_bail!("key `{key}` step {i}: not a JPEG or PNG (first bytes: {})", if head.is_empty() { "none, empty".into() } else { head.join(" ") });
                }
            }
            Ok(frames)
        }
        _ => decode_bail!("key `{key}` missing"),
    }
}

/// Writes `v` (T × w) into columns `col..col+w` of the row-major T × `dim` matrix `out`.
fn interleave(out: &mut [f32], dim: usize, col: usize, v: &[f32], w: usize) {
    for (row, chunk) in out.chunks_exact_mut(dim).zip(v.chunks_exact(w)) {
        row[col..col + w].copy_from_slice(chunk);
    }
}

/// Octo/OpenVLA `rel2abs_gripper_actions`: threshold ±0.1 into −1 (close) / +1 (open) / 0 (no change),
/// carry the last command forward, start from the opposite of the first command (open if none),
/// then map −1/+1 → 0/1.
pub fn rel2abs_gripper(actions: &[f32]) -> Vec<f32> {
    let th: Vec<i32> = actions.iter().map(|&a| if a < -0.1 { 1 } else if a > 0.1 { -1 } else { 0 }).collect();
    let first = th.iter().copied().find(|&x| x != 0).unwrap_or(0);
    let mut carry = if first == 0 { 1 } else { -first };
    th.iter()
        .map(|&x| {
            if x != 0 {
                carry = x;
            }
            carry as f32 / 2.0 + 0.5
        })
        .collect()
}

/// Column name of an extra feature (docs/shards.md): `steps/` dropped, `/` → `.`, `.original` on collision.
pub fn column_name(key: &str, steps: &str, per_step: bool) -> String {
    let base = if per_step { key.strip_prefix(steps).and_then(|k| k.strip_prefix('/')).unwrap_or(key) } else { key };
    let name = base.replace('/', ".");
    let collides = STANDARD_COLUMNS.contains(&name.as_str()) || name.starts_with(IMAGE_PREFIX) || name.starts_with(MASK_PREFIX);
    if collides { format!("{name}.original") } else { name }
}

/// Every field not consumed as camera, mask or instruction, sorted by key.
fn extras(raw: RawEpisode, steps: &str) -> Vec<Feature> {
    raw.fields.into_values().map(|(leaf, data)| extra_feature(&leaf, data, raw.t, steps)).collect()
}

fn extra_feature(leaf: &Leaf, data: Data, t: usize, steps: &str) -> Feature {
    let blocks = if leaf.per_step { t } else { 1 };
    let shape: Vec<usize> = match &leaf.kind {
        LeafKind::Image { .. } | LeafKind::Text => Vec::new(),
        LeafKind::Tensor { .. } => {
            // Unknown dimensions (episode-level only) are resolved from the value count.
            let known: usize = leaf.shape.iter().flatten().product();
            let per_block = data.len().checked_div(blocks).unwrap_or(0);
            let unknown = per_block.checked_div(known).unwrap_or(0);
            leaf.shape.iter().map(|d| d.unwrap_or(unknown)).collect()
        }
    };
    let textual = matches!(leaf.kind, LeafKind::Text | LeafKind::Tensor { dtype: Dtype::Str, .. });
    let values = match data {
        Data::F32(v) => Values::F32(v),
        Data::I64(v) => Values::I64(v),
        Data::Bool(v) => Values::Bool(v),
        Data::Bytes(v) if textual && v.iter().all(|b| std::str::from_utf8(b).is_ok()) => {
            Values::Str(v.iter().map(|b| String::from_utf8_lossy(b).into_owned()).collect())
        }
        Data::Bytes(v) => Values::Bytes(v),
    };
    Feature { name: column_name(&leaf.key, steps, leaf.per_step), shape, scope: if leaf.per_step { Scope::Step } else { Scope::Episode }, values }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::example::Example;
    use crate::fixtures::{FixtureConfig, Schema};
    use proptest::prelude::*;

    /// One small real-shaped fixture record per schema, with its features spec and adapter.
    fn samples() -> Vec<(Vec<u8>, FeaturesSpec, Adapter)> {
        Schema::ALL
            .iter()
            .filter(|s| **s != Schema::Droid100)
            .map(|&schema| {
                let cfg = FixtureConfig { schema, height: 8, width: 8, steps_min: 2, steps_max: 3, ..FixtureConfig::default() };
                let dir = tempfile::tempdir().unwrap();
                crate::fixtures::write(&FixtureConfig { episodes: 0, ..cfg.clone() }, dir.path()).unwrap();
                let spec = FeaturesSpec::parse("f", &std::fs::read(dir.path().join("features.json")).unwrap()).unwrap();
                let kind = AdapterKind::for_dataset(schema.dataset()).unwrap();
                let adapter = Adapter::new(kind, schema.dataset(), &spec, "f", None).unwrap();
                let rec = Example::from_features(cfg.episode("train", 0).into_iter().map(|f| (f.key, f.value))).to_bytes();
                (rec, spec, adapter)
            })
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        /// Corrupted episode records (byte flips, truncation) through protobuf decoding, shape checks and
        /// every adapter: an error or an episode, never a panic.
        #[test]
        fn decode_path_never_panics(which in 0usize..4, flips in proptest::collection::vec((any::<usize>(), 1u8..=255), 1..6), cut in any::<usize>()) {
            thread_local!(static SAMPLES: Vec<(Vec<u8>, FeaturesSpec, Adapter)> = samples());
            SAMPLES.with(|s| {
                let (rec, spec, adapter) = &s[which % s.len()];
                let mut bytes = rec.clone();
                for (at, x) in &flips { let i = at % bytes.len(); bytes[i] ^= x; }
                bytes.truncate(bytes.len() - cut % (bytes.len() / 4 + 1));
                let _ = Example::parse(bytes.into()).and_then(|ex| RawEpisode::decode(spec, ex.into_map())).and_then(|raw| adapter.episode(raw, 0));
            });
        }
    }

    #[test]
    fn every_adapter_reads_its_fixture() {
        for (rec, spec, adapter) in samples() {
            let raw = RawEpisode::decode(&spec, Example::parse(rec.into()).unwrap().into_map()).unwrap();
            let ep = adapter.episode(raw, 5).unwrap();
            assert_eq!(ep.action.len(), ep.len() * 7);
            assert_eq!(ep.state.len(), ep.len() * adapter.state_dim());
            assert_eq!(ep.masks.len(), ep.cameras.len().min(3));
        }
    }

    #[test]
    fn rel2abs_matches_octo() {
        // No command at all: open throughout.
        assert_eq!(rel2abs_gripper(&[0.0, 0.05, -0.05]), vec![1.0, 1.0, 1.0]);
        // First command is "close" (+1): start open, close at step 2, reopen at step 4.
        assert_eq!(rel2abs_gripper(&[0.0, 0.0, 1.0, 0.0, -1.0, 0.0]), vec![1.0, 1.0, 0.0, 0.0, 1.0, 1.0]);
        // First command is "open" (−1): the gripper started closed.
        assert_eq!(rel2abs_gripper(&[0.0, -0.5, 0.0]), vec![0.0, 1.0, 1.0]);
    }

    #[test]
    fn column_names_follow_docs() {
        assert_eq!(column_name("steps/observation/joint_position", "steps", true), "observation.joint_position");
        assert_eq!(column_name("steps/action_dict/gripper_position", "steps", true), "action_dict.gripper_position");
        assert_eq!(column_name("episode_metadata/file_path", "steps", false), "episode_metadata.file_path");
        assert_eq!(column_name("aspects/success", "steps", false), "aspects.success");
        assert_eq!(column_name("steps/action", "steps", true), "action.original");
        assert_eq!(column_name("steps/observation/state", "steps", true), "observation.state.original");
    }

    #[test]
    fn adapters_by_dataset_name() {
        assert_eq!(AdapterKind::for_dataset("r2d2_faceblur"), Some(AdapterKind::Droid));
        assert_eq!(AdapterKind::for_dataset("droid_101"), Some(AdapterKind::Droid));
        assert_eq!(AdapterKind::for_dataset("bridge_dataset"), Some(AdapterKind::Bridge));
        assert_eq!(AdapterKind::for_dataset("bridge"), Some(AdapterKind::BridgeOxe));
        assert_eq!(AdapterKind::for_dataset("fractal20220817_data"), Some(AdapterKind::Fractal));
        assert_eq!(AdapterKind::for_dataset("kuka"), None);
        assert!(AdapterKind::parse("nope").unwrap_err().to_string().contains("known: droid, bridge, bridge_oxe, fractal, images"));
    }
}
