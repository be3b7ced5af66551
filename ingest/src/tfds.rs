//! TFDS metadata (`features.json`, `dataset_info.json`) and decoding one episode Example against it.
//!
//! `features.json` is a tree of FeaturesDict / Dataset / Tensor / Scalar / Image / Text / ClassLabel
//! nodes; flattening it with `/` gives the Example keys (`steps/observation/image_0`). Inside the
//! `Dataset` (`steps`) every key holds all T steps concatenated; T is the length of `steps/is_first`.

use std::collections::BTreeMap;
use std::io::Read;

use bytes::Bytes;
use serde_json::Value;

use crate::error::{decode_bail, DecodeError, Error, Result};
use crate::example::{Feature, Kind};

/// Element type as declared in features.json.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    F16,
    F32,
    F64,
    Bool,
    I8,
    I16,
    I32,
    I64,
    U8,
    U16,
    U32,
    U64,
    Str,
}

impl Dtype {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "float16" => Self::F16,
            "float32" => Self::F32,
            "float64" => Self::F64,
            "bool" => Self::Bool,
            "int8" => Self::I8,
            "int16" => Self::I16,
            "int32" => Self::I32,
            "int64" => Self::I64,
            "uint8" => Self::U8,
            "uint16" => Self::U16,
            "uint32" => Self::U32,
            "uint64" => Self::U64,
            "string" => Self::Str,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::F16 => "float16",
            Self::F32 => "float32",
            Self::F64 => "float64",
            Self::Bool => "bool",
            Self::I8 => "int8",
            Self::I16 => "int16",
            Self::I32 => "int32",
            Self::I64 => "int64",
            Self::U8 => "uint8",
            Self::U16 => "uint16",
            Self::U32 => "uint32",
            Self::U64 => "uint64",
            Self::Str => "string",
        }
    }

    /// The Example list type TFDS serializes this dtype to (float64 → float32 `float_list`).
    pub fn wire(self) -> &'static str {
        match self {
            Self::F16 | Self::F32 | Self::F64 => "float_list",
            Self::Str => "bytes_list",
            _ => "int64_list",
        }
    }

    /// Bytes per element in `encoding: bytes|zlib` tensors (`tobytes()`, little-endian).
    fn size(self) -> usize {
        match self {
            Self::Bool | Self::I8 | Self::U8 => 1,
            Self::F16 | Self::I16 | Self::U16 => 2,
            Self::F32 | Self::I32 | Self::U32 => 4,
            Self::F64 | Self::I64 | Self::U64 => 8,
            Self::Str => 0,
        }
    }
}

/// Tensor encoding (`none`: native list; `bytes`/`zlib`: one raw `tobytes()` blob per value).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    None,
    Bytes,
    Zlib,
}

/// A leaf feature of features.json.
#[derive(Debug, Clone, PartialEq)]
pub enum LeafKind {
    /// Tensor / Scalar / ClassLabel.
    Tensor { dtype: Dtype, encoding: Encoding },
    /// One encoded image per value; `format` from `encodingFormat` (absent = PNG for arrays in TFDS).
    Image { format: Option<String>, channels: Option<usize> },
    /// UTF-8 text.
    Text,
}

/// One flattened key.
#[derive(Debug, Clone, PartialEq)]
pub struct Leaf {
    /// Example key, e.g. `steps/observation/image_0`, `episode_metadata/file_path`.
    pub key: String,
    /// Inside the `steps` Dataset (T values blocks) or episode-level (one block).
    pub per_step: bool,
    /// Declared shape of one block (per step for step features); `None` = unknown (`-1`).
    pub shape: Vec<Option<usize>>,
    pub kind: LeafKind,
}

impl Leaf {
    /// Values one block holds on the wire: 1 for images, text, strings and bytes/zlib tensors (one blob),
    /// prod(shape) otherwise; `None` if the shape has an unknown dimension.
    fn block_len(&self) -> Option<usize> {
        match &self.kind {
            LeafKind::Tensor { dtype, encoding: Encoding::None } if *dtype != Dtype::Str => {
                self.shape.iter().try_fold(1usize, |acc, d| d.map(|d| acc * d))
            }
            LeafKind::Tensor { dtype: Dtype::Str, encoding: Encoding::None } => self.shape.iter().try_fold(1usize, |acc, d| d.map(|d| acc * d)),
            _ => Some(1),
        }
    }

    /// Number of elements in one block after decoding (prod(shape)), when known.
    pub fn elements(&self) -> Option<usize> {
        match &self.kind {
            LeafKind::Image { .. } | LeafKind::Text => Some(1),
            LeafKind::Tensor { .. } => self.shape.iter().try_fold(1usize, |acc, d| d.map(|d| acc * d)),
        }
    }

    fn expected_wire(&self) -> &'static str {
        match &self.kind {
            LeafKind::Tensor { dtype, encoding: Encoding::None } => dtype.wire(),
            _ => "bytes_list",
        }
    }

    /// Human-readable declaration for messages: `float32[7]`, `image`, `text`.
    pub fn describe(&self) -> String {
        let dims: Vec<String> = self.shape.iter().map(|d| d.map_or("-1".into(), |d| d.to_string())).collect();
        match &self.kind {
            LeafKind::Tensor { dtype, .. } => format!("{}[{}]", dtype.name(), dims.join(",")),
            LeafKind::Image { .. } => format!("image[{}]", dims.join(",")),
            LeafKind::Text => "text".into(),
        }
    }
}

/// The flattened `features.json`: leaves sorted by key.
#[derive(Debug, Clone, PartialEq)]
pub struct FeaturesSpec {
    pub leaves: Vec<Leaf>,
    /// Name of the Dataset feature (`steps`).
    pub steps: String,
}

impl FeaturesSpec {
    /// Parses `features.json`; `file` names it in errors.
    pub fn parse(file: &str, json: &[u8]) -> Result<Self> {
        let root: Value = serde_json::from_slice(json).map_err(|e| Error::metadata(file, format!("invalid JSON: {e}")))?;
        let mut leaves = Vec::new();
        let mut steps = None;
        walk(file, &root, "", false, &mut leaves, &mut steps)?;
        let steps = steps.ok_or_else(|| Error::metadata(file, "no tfds.features.Dataset (the `steps` sequence): not an RLDS dataset"))?;
        leaves.sort_by(|a, b| a.key.cmp(&b.key));
        let is_first = format!("{steps}/is_first");
        if !leaves.iter().any(|l| l.key == is_first && l.per_step) {
            return Err(Error::metadata(file, format!("`{is_first}` is not declared; T cannot be determined")));
        }
        Ok(FeaturesSpec { leaves, steps })
    }

    pub fn leaf(&self, key: &str) -> Option<&Leaf> {
        self.leaves.iter().find(|l| l.key == key)
    }
}

fn class_name(node: &Value) -> &str {
    let full = node.get("pythonClassName").and_then(Value::as_str).unwrap_or("");
    full.rsplit('.').next().unwrap_or(full)
}

fn join(prefix: &str, name: &str) -> String {
    if prefix.is_empty() { name.to_string() } else { format!("{prefix}/{name}") }
}

fn walk(file: &str, node: &Value, key: &str, per_step: bool, out: &mut Vec<Leaf>, steps: &mut Option<String>) -> Result<()> {
    let err = |reason: String| Error::metadata(file, format!("feature `{}`: {reason}", if key.is_empty() { "<root>" } else { key }));
    let shape = |obj: &Value| -> Result<Vec<Option<usize>>> {
        let dims = obj.get("shape").and_then(|s| s.get("dimensions"));
        let Some(dims) = dims else { return Ok(Vec::new()) }; // `"shape": {}` is a scalar
        let dims = dims.as_array().ok_or_else(|| err("shape.dimensions is not a list".into()))?;
        dims.iter()
            .map(|d| {
                let n = match d {
                    Value::String(s) => s.parse::<i64>().ok(),
                    Value::Number(n) => n.as_i64(),
                    _ => None,
                };
                match n {
                    Some(-1) => Ok(None),
                    Some(n) if n >= 0 => Ok(Some(n as usize)),
                    _ => Err(err(format!("bad dimension {d}"))),
                }
            })
            .collect()
    };
    match class_name(node) {
        "FeaturesDict" => {
            let feats = node
                .get("featuresDict")
                .and_then(|d| d.get("features"))
                .and_then(Value::as_object)
                .ok_or_else(|| err("FeaturesDict without featuresDict.features".into()))?;
            for (name, child) in feats {
                walk(file, child, &join(key, name), per_step, out, steps)?;
            }
        }
        "Dataset" | "Sequence" => {
            if per_step {
                return Err(err("nested sequences (ragged features) are not supported".into()));
            }
            if steps.is_some() {
                return Err(err("more than one Dataset/Sequence feature".into()));
            }
            let inner = node.get("sequence").and_then(|s| s.get("feature")).ok_or_else(|| err("Dataset without sequence.feature".into()))?;
            *steps = Some(key.to_string());
            walk(file, inner, key, true, out, steps)?;
        }
        "Tensor" | "Scalar" => {
            let t = node.get("tensor").ok_or_else(|| err("Tensor without `tensor`".into()))?;
            let dtype_s = t.get("dtype").and_then(Value::as_str).ok_or_else(|| err("tensor.dtype missing".into()))?;
            let dtype = Dtype::parse(dtype_s).ok_or_else(|| err(format!("unsupported dtype `{dtype_s}`")))?;
            let encoding = match t.get("encoding").and_then(Value::as_str).unwrap_or("none") {
                "none" => Encoding::None,
                "bytes" => Encoding::Bytes,
                "zlib" => Encoding::Zlib,
                other => return Err(err(format!("unsupported encoding `{other}`"))),
            };
            if encoding != Encoding::None && dtype == Dtype::Str {
                return Err(err("string tensors with bytes/zlib encoding are not supported".into()));
            }
            let shape = shape(t)?;
            let leaf = Leaf { key: key.to_string(), per_step, shape, kind: LeafKind::Tensor { dtype, encoding } };
            if per_step && leaf.block_len().is_none() && encoding == Encoding::None {
                return Err(err(format!("per-step tensor {} has an unknown dimension (TFDS cannot serialize that without bytes encoding)", leaf.describe())));
            }
            out.push(leaf);
        }
        "ClassLabel" => out.push(Leaf { key: key.to_string(), per_step, shape: Vec::new(), kind: LeafKind::Tensor { dtype: Dtype::I64, encoding: Encoding::None } }),
        "Image" => {
            let im = node.get("image").ok_or_else(|| err("Image without `image`".into()))?;
            let shape = shape(im)?;
            let format = im.get("encodingFormat").and_then(Value::as_str).map(str::to_string);
            let channels = shape.get(2).copied().flatten();
            out.push(Leaf { key: key.to_string(), per_step, shape, kind: LeafKind::Image { format, channels } });
        }
        "Text" => out.push(Leaf { key: key.to_string(), per_step, shape: Vec::new(), kind: LeafKind::Text }),
        "" => return Err(err("node without pythonClassName".into())),
        other => return Err(err(format!("unsupported feature class `{other}`"))),
    }
    Ok(())
}

/// One split of `dataset_info.json`.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitInfo {
    pub name: String,
    /// Episodes per shard, in shard order.
    pub shard_lengths: Vec<u64>,
    pub filepath_template: String,
    /// `numBytes` (serialized example bytes, without framing), when present.
    pub num_bytes: Option<u64>,
}

/// The fields of `dataset_info.json` the reader needs.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetInfo {
    /// Builder name: the shard file prefix (`r2d2_faceblur` for DROID 1.0.0, not the directory name).
    pub name: String,
    pub version: String,
    pub file_format: String,
    pub splits: Vec<SplitInfo>,
}

pub const DEFAULT_TEMPLATE: &str = "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}";

fn as_u64(v: &Value) -> Option<u64> {
    match v {
        Value::String(s) => s.parse().ok(),
        Value::Number(n) => n.as_u64(),
        _ => None,
    }
}

impl DatasetInfo {
    pub fn parse(file: &str, json: &[u8]) -> Result<Self> {
        let v: Value = serde_json::from_slice(json).map_err(|e| Error::metadata(file, format!("invalid JSON: {e}")))?;
        let s = |k: &str| v.get(k).and_then(Value::as_str).map(str::to_string);
        let name = s("name").ok_or_else(|| Error::metadata(file, "`name` missing"))?;
        let version = s("version").ok_or_else(|| Error::metadata(file, "`version` missing"))?;
        let file_format = s("fileFormat").unwrap_or_else(|| "tfrecord".into());
        if file_format != "tfrecord" {
            return Err(Error::metadata(file, format!("fileFormat `{file_format}` is not supported (only tfrecord)")));
        }
        let splits = v.get("splits").and_then(Value::as_array).ok_or_else(|| Error::metadata(file, "`splits` missing"))?;
        let splits = splits
            .iter()
            .enumerate()
            .map(|(i, sp)| {
                let e = |r: &str| Error::metadata(file, format!("splits[{i}]: {r}"));
                let name = sp.get("name").and_then(Value::as_str).ok_or_else(|| e("`name` missing"))?.to_string();
                let lengths = sp.get("shardLengths").and_then(Value::as_array).ok_or_else(|| e("`shardLengths` missing"))?;
                let shard_lengths = lengths.iter().map(|l| as_u64(l).ok_or_else(|| e(&format!("bad shard length {l}")))).collect::<Result<_>>()?;
                let filepath_template = sp.get("filepathTemplate").and_then(Value::as_str).unwrap_or(DEFAULT_TEMPLATE).to_string();
                let num_bytes = sp.get("numBytes").and_then(as_u64);
                Ok(SplitInfo { name, shard_lengths, filepath_template, num_bytes })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(DatasetInfo { name, version, file_format, splits })
    }

    pub fn split(&self, name: &str) -> Option<&SplitInfo> {
        self.splits.iter().find(|s| s.name == name)
    }

    /// Shard file names of `split`, rendered from its `filepathTemplate`.
    pub fn shard_files(&self, split: &SplitInfo) -> std::result::Result<Vec<String>, String> {
        let n = split.shard_lengths.len();
        (0..n).map(|i| render_template(&split.filepath_template, &self.name, &split.name, &self.file_format, i, n)).collect()
    }
}

/// Renders a TFDS `filepathTemplate` (tensorflow_datasets/core/naming.py) for shard `i` of `n`.
pub fn render_template(template: &str, dataset: &str, split: &str, format: &str, i: usize, n: usize) -> std::result::Result<String, String> {
    let mut out = String::new();
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let close = rest[open..].find('}').ok_or_else(|| format!("unclosed `{{` in filepathTemplate `{template}`"))? + open;
        let var = &rest[open + 1..close];
        match var {
            "DATASET" => out.push_str(dataset),
            "SPLIT" => out.push_str(split),
            "FILEFORMAT" => out.push_str(format),
            "SHARD_INDEX" => out.push_str(&format!("{i:05}")),
            "NUM_SHARDS" => out.push_str(&format!("{n:05}")),
            "SHARD_X_OF_Y" => out.push_str(&format!("{i:05}-of-{n:05}")),
            other => return Err(format!("unknown variable `{{{other}}}` in filepathTemplate `{template}`")),
        }
        rest = &rest[close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// Decoded values of one key.
#[derive(Debug, Clone, PartialEq)]
pub enum Data {
    F32(Vec<f32>),
    I64(Vec<i64>),
    Bool(Vec<bool>),
    /// Images, text, strings: one entry per value.
    Bytes(Vec<Bytes>),
}

impl Data {
    pub fn len(&self) -> usize {
        match self {
            Data::F32(v) => v.len(),
            Data::I64(v) => v.len(),
            Data::Bool(v) => v.len(),
            Data::Bytes(v) => v.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// One episode's features, checked against features.json: every step key holds T blocks.
#[derive(Debug, Clone, PartialEq)]
pub struct RawEpisode {
    /// Number of steps.
    pub t: usize,
    /// Key → (its declaration, its values).
    pub fields: BTreeMap<String, (Leaf, Data)>,
}

impl RawEpisode {
    /// Decodes and shape-checks an Example's features against `spec`.
    pub fn decode(spec: &FeaturesSpec, mut map: BTreeMap<String, Feature>) -> std::result::Result<Self, DecodeError> {
        let is_first = format!("{}/is_first", spec.steps);
        let t = match map.get(&is_first) {
            Some(f) => f.len(),
            None => decode_bail!("key `{is_first}` missing: T cannot be determined"),
        };
        let mut fields = BTreeMap::new();
        for leaf in &spec.leaves {
            let Some(feature) = map.remove(&leaf.key) else {
                decode_bail!("key `{}` (declared {}) missing from the record", leaf.key, leaf.describe());
            };
            let data = decode_leaf(leaf, feature, t)?;
            fields.insert(leaf.key.clone(), (leaf.clone(), data));
        }
        Ok(RawEpisode { t, fields })
    }

    /// Values of `key`, if declared.
    pub fn get(&self, key: &str) -> Option<&Data> {
        self.fields.get(key).map(|(_, d)| d)
    }

    /// Float values of `key` with `width` values per step (a declared float feature, or bool/int cast).
    pub fn floats(&self, key: &str, width: usize) -> std::result::Result<Vec<f32>, DecodeError> {
        let v: Vec<f32> = match self.get(key) {
            Some(Data::F32(v)) => v.clone(),
            Some(Data::I64(v)) => v.iter().map(|&x| x as f32).collect(),
            Some(Data::Bool(v)) => v.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect(),
            Some(Data::Bytes(_)) => decode_bail!("key `{key}` holds bytes, a number was expected"),
            None => decode_bail!("key `{key}` missing"),
        };
        if v.len() != self.t * width {
            decode_bail!("key `{key}`: expected {width} values per step ({} for T = {}), got {}", self.t * width, self.t, v.len());
        }
        Ok(v)
    }
}

fn decode_leaf(leaf: &Leaf, feature: Feature, t: usize) -> std::result::Result<Data, DecodeError> {
    let key = &leaf.key;
    let wire = leaf.expected_wire();
    let got = feature.kind_name();
    // An empty Feature (no list at all) is an empty list of any type.
    if got != wire && got != "empty" {
        decode_bail!("key `{key}`: declared {} is stored as {wire}, the record has {got}", leaf.describe());
    }
    let count = feature.len();
    let blocks = if leaf.per_step { t } else { 1 };
    match leaf.block_len() {
        Some(per) => {
            if count != blocks * per {
                let unit = if leaf.per_step { format!("T = {t} × {per}") } else { format!("{per}") };
                decode_bail!("key `{key}`: declared {} expects {unit} = {} values, got {count}", leaf.describe(), blocks * per);
            }
        }
        None => {
            // Episode-level tensor with an unknown dimension: any multiple of the known dims.
            let known: usize = leaf.shape.iter().flatten().product();
            if known > 0 && !count.is_multiple_of(known) {
                decode_bail!("key `{key}`: declared {} expects a multiple of {known} values, got {count}", leaf.describe());
            }
        }
    }
    let data = match (feature.kind, &leaf.kind) {
        (None, LeafKind::Tensor { dtype, encoding: Encoding::None }) => empty_of(*dtype),
        (None, _) => Data::Bytes(Vec::new()),
        (Some(Kind::FloatList(l)), _) => Data::F32(l.value),
        (Some(Kind::Int64List(l)), LeafKind::Tensor { dtype: Dtype::Bool, .. }) => Data::Bool(l.value.into_iter().map(|v| v != 0).collect()),
        (Some(Kind::Int64List(l)), _) => Data::I64(l.value),
        (Some(Kind::BytesList(l)), LeafKind::Tensor { dtype, encoding: enc @ (Encoding::Bytes | Encoding::Zlib) }) => decode_blobs(leaf, *dtype, *enc, l.value)?,
        (Some(Kind::BytesList(l)), _) => Data::Bytes(l.value),
    };
    Ok(data)
}

fn empty_of(dtype: Dtype) -> Data {
    match dtype.wire() {
        "float_list" => Data::F32(Vec::new()),
        "bytes_list" => Data::Bytes(Vec::new()),
        _ if dtype == Dtype::Bool => Data::Bool(Vec::new()),
        _ => Data::I64(Vec::new()),
    }
}

/// `encoding: bytes|zlib`: each value is `np.asarray(x, dtype).tobytes()` (little-endian), zlib-deflated for zlib.
fn decode_blobs(leaf: &Leaf, dtype: Dtype, enc: Encoding, blobs: Vec<Bytes>) -> std::result::Result<Data, DecodeError> {
    let key = &leaf.key;
    let size = dtype.size();
    let mut raw = Vec::new();
    for (i, blob) in blobs.iter().enumerate() {
        let start = raw.len();
        match enc {
            Encoding::Zlib => {
                // Bound the inflated size by what the shape allows (a zlib bomb cannot grow it further).
                let limit = leaf.elements().map_or(u64::MAX, |n| (n * size) as u64 + 1);
                flate2::read::ZlibDecoder::new(blob.as_ref())
                    .take(limit)
                    .read_to_end(&mut raw)
                    .map_err(|e| DecodeError(format!("key `{key}` value {i}: zlib: {e}")))?;
            }
            _ => raw.extend_from_slice(blob),
        }
        let n = raw.len() - start;
        if let Some(elems) = leaf.elements() {
            if n != elems * size {
                decode_bail!("key `{key}` value {i}: {} expects {} bytes, got {n}", leaf.describe(), elems * size);
            }
        } else if !n.is_multiple_of(size.max(1)) {
            decode_bail!("key `{key}` value {i}: {n} bytes is not a multiple of {size}");
        }
    }
    let chunks = raw.chunks_exact(size.max(1));
    let le = |c: &[u8], n: usize| -> [u8; 8] {
        let mut b = [0u8; 8];
        b[..n].copy_from_slice(&c[..n]);
        b
    };
    Ok(match dtype {
        Dtype::F32 => Data::F32(chunks.map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()),
        Dtype::F64 => Data::F32(chunks.map(|c| f64::from_le_bytes(le(c, 8)) as f32).collect()),
        Dtype::F16 => Data::F32(chunks.map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]]))).collect()),
        Dtype::Bool => Data::Bool(chunks.map(|c| c[0] != 0).collect()),
        Dtype::I8 => Data::I64(chunks.map(|c| c[0] as i8 as i64).collect()),
        Dtype::U8 => Data::I64(chunks.map(|c| c[0] as i64).collect()),
        Dtype::I16 => Data::I64(chunks.map(|c| i16::from_le_bytes([c[0], c[1]]) as i64).collect()),
        Dtype::U16 => Data::I64(chunks.map(|c| u16::from_le_bytes([c[0], c[1]]) as i64).collect()),
        Dtype::I32 => Data::I64(chunks.map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as i64).collect()),
        Dtype::U32 => Data::I64(chunks.map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]) as i64).collect()),
        // uint64 is bit-cast to int64, as TFDS does for its Int64List.
        Dtype::I64 | Dtype::U64 => Data::I64(chunks.map(|c| i64::from_le_bytes(le(c, 8))).collect()),
        Dtype::Str => decode_bail!("key `{key}`: string tensors cannot use bytes encoding"),
    })
}

/// IEEE half → single (no `half` crate for one conversion).
fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let mant = (h & 0x3ff) as u32;
    let bits = match exp {
        0 if mant == 0 => sign,
        0 => {
            // Subnormal: normalize.
            let shift = mant.leading_zeros() - 21;
            sign | ((127 - 15 - shift + 1) << 23) | (((mant << shift) & 0x3ff) << 13)
        }
        0x1f => sign | 0x7f80_0000 | (mant << 13),
        _ => sign | ((exp + 127 - 15) << 23) | (mant << 13),
    };
    f32::from_bits(bits)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::example::Example;

    pub(crate) const OCTO: &str = "../../shared/fixtures/octo_bridge_debug/bridge_dataset/1.0.0";

    fn octo(name: &str) -> Vec<u8> {
        std::fs::read(format!("{}/{OCTO}/{name}", env!("CARGO_MANIFEST_DIR"))).unwrap()
    }

    #[test]
    fn octo_features_flatten_to_the_keys_on_disk() {
        let spec = FeaturesSpec::parse("features.json", &octo("features.json")).unwrap();
        assert_eq!(spec.steps, "steps");
        let keys: Vec<&str> = spec.leaves.iter().map(|l| l.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "episode_metadata/episode_id",
                "episode_metadata/file_path",
                "episode_metadata/has_image_0",
                "episode_metadata/has_image_1",
                "episode_metadata/has_image_2",
                "episode_metadata/has_image_3",
                "episode_metadata/has_language",
                "steps/action",
                "steps/discount",
                "steps/is_first",
                "steps/is_last",
                "steps/is_terminal",
                "steps/language_embedding",
                "steps/language_instruction",
                "steps/observation/image_0",
                "steps/observation/image_1",
                "steps/observation/image_2",
                "steps/observation/image_3",
                "steps/observation/state",
                "steps/reward",
            ]
        );
        let img = spec.leaf("steps/observation/image_0").unwrap();
        assert_eq!(img.shape, vec![Some(64), Some(64), Some(3)]);
        assert_eq!(img.kind, LeafKind::Image { format: Some("jpeg".into()), channels: Some(3) });
        assert_eq!(spec.leaf("episode_metadata/episode_id").unwrap().kind, LeafKind::Tensor { dtype: Dtype::I32, encoding: Encoding::None });
    }

    #[test]
    fn octo_dataset_info_gives_shard_names() {
        let info = DatasetInfo::parse("dataset_info.json", &octo("dataset_info.json")).unwrap();
        assert_eq!((info.name.as_str(), info.version.as_str()), ("bridge_dataset", "1.0.0"));
        let train = info.split("train").unwrap();
        assert_eq!(train.shard_lengths, vec![25]);
        assert_eq!(train.num_bytes, Some(3_474_742));
        assert_eq!(info.shard_files(train).unwrap(), vec!["bridge_dataset-train.tfrecord-00000-of-00001"]);
    }

    #[test]
    fn templates_render_like_tfds() {
        let r = |t: &str| render_template(t, "droid_101", "train", "tfrecord", 7, 2048);
        assert_eq!(r(DEFAULT_TEMPLATE).unwrap(), "droid_101-train.tfrecord-00007-of-02048");
        assert_eq!(r("{SPLIT}/{DATASET}_{SHARD_INDEX}_{NUM_SHARDS}").unwrap(), "train/droid_101_00007_02048");
        assert!(r("{DATASET}-{BOGUS}").unwrap_err().contains("unknown variable `{BOGUS}`"));
    }

    fn spec_of(json: &str) -> FeaturesSpec {
        FeaturesSpec::parse("f.json", json.as_bytes()).unwrap()
    }

    fn tensor(shape: &[&str], dtype: &str, encoding: &str) -> String {
        format!(
            r#"{{"pythonClassName":"tensorflow_datasets.core.features.tensor_feature.Tensor","tensor":{{"shape":{{"dimensions":{}}},"dtype":"{dtype}","encoding":"{encoding}"}}}}"#,
            serde_json::to_string(shape).unwrap()
        )
    }

    fn steps_spec(step_feats: &[(&str, String)]) -> FeaturesSpec {
        let mut feats = vec![("is_first".to_string(), r#"{"pythonClassName":"tensorflow_datasets.core.features.scalar.Scalar","tensor":{"shape":{},"dtype":"bool","encoding":"none"}}"#.to_string())];
        feats.extend(step_feats.iter().map(|(k, v)| (k.to_string(), v.clone())));
        let body: Vec<String> = feats.iter().map(|(k, v)| format!("\"{k}\":{v}")).collect();
        spec_of(&format!(
            r#"{{"pythonClassName":"tensorflow_datasets.core.features.features_dict.FeaturesDict","featuresDict":{{"features":{{"steps":{{"pythonClassName":"tensorflow_datasets.core.features.dataset_feature.Dataset","sequence":{{"feature":{{"pythonClassName":"tensorflow_datasets.core.features.features_dict.FeaturesDict","featuresDict":{{"features":{{{}}}}}}},"length":"-1"}}}}}}}}}}"#,
            body.join(",")
        ))
    }

    fn map(items: Vec<(&str, Feature)>) -> BTreeMap<String, Feature> {
        Example::from_features(items.into_iter().map(|(k, v)| (k.to_string(), v))).into_map()
    }

    #[test]
    fn shapes_are_checked_per_key() {
        let spec = steps_spec(&[("pos", tensor(&["3"], "float64", "none"))]);
        let ok = RawEpisode::decode(&spec, map(vec![("steps/is_first", Feature::ints(vec![1, 0])), ("steps/pos", Feature::floats(vec![0.5; 6]))])).unwrap();
        assert_eq!(ok.t, 2);
        assert_eq!(ok.get("steps/pos"), Some(&Data::F32(vec![0.5; 6])));
        assert_eq!(ok.get("steps/is_first"), Some(&Data::Bool(vec![true, false])));
        let bad = RawEpisode::decode(&spec, map(vec![("steps/is_first", Feature::ints(vec![1, 0])), ("steps/pos", Feature::floats(vec![0.5; 5]))])).unwrap_err();
        assert_eq!(bad.0, "key `steps/pos`: declared float64[3] expects T = 2 × 3 = 6 values, got 5");
        let wrong_type = RawEpisode::decode(&spec, map(vec![("steps/is_first", Feature::ints(vec![1])), ("steps/pos", Feature::ints(vec![1, 2, 3]))])).unwrap_err();
        assert_eq!(wrong_type.0, "key `steps/pos`: declared float64[3] is stored as float_list, the record has int64_list");
        let missing = RawEpisode::decode(&spec, map(vec![("steps/is_first", Feature::ints(vec![1]))])).unwrap_err();
        assert_eq!(missing.0, "key `steps/pos` (declared float64[3]) missing from the record");
    }

    #[test]
    fn bytes_and_zlib_tensors_decode() {
        use std::io::Write;
        let spec = steps_spec(&[("a", tensor(&["2"], "float64", "bytes")), ("b", tensor(&["3"], "int16", "zlib"))]);
        let a: Vec<Bytes> = [[1.5f64, -2.0], [3.0, 4.25]].iter().map(|p| Bytes::from(p.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>())).collect();
        let b: Vec<Bytes> = [[1i16, -2, 300], [4, 5, -32768]]
            .iter()
            .map(|p| {
                let raw: Vec<u8> = p.iter().flat_map(|x| x.to_le_bytes()).collect();
                let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
                z.write_all(&raw).unwrap();
                Bytes::from(z.finish().unwrap())
            })
            .collect();
        let ep = RawEpisode::decode(&spec, map(vec![("steps/is_first", Feature::ints(vec![1, 0])), ("steps/a", Feature::bytes(a)), ("steps/b", Feature::bytes(b))])).unwrap();
        assert_eq!(ep.get("steps/a"), Some(&Data::F32(vec![1.5, -2.0, 3.0, 4.25])));
        assert_eq!(ep.get("steps/b"), Some(&Data::I64(vec![1, -2, 300, 4, 5, -32768])));
    }

    #[test]
    fn wrong_features_json_is_a_clear_error() {
        let e = FeaturesSpec::parse("x/features.json", br#"{"pythonClassName":"tensorflow_datasets.core.features.features_dict.FeaturesDict","featuresDict":{"features":{"a":{"pythonClassName":"tensorflow_datasets.core.features.tensor_feature.Tensor","tensor":{"shape":{},"dtype":"complex64","encoding":"none"}}}}}"#).unwrap_err();
        assert_eq!(e.to_string(), "x/features.json: feature `a`: unsupported dtype `complex64`");
        let e = FeaturesSpec::parse("x/features.json", b"{not json").unwrap_err();
        assert!(e.to_string().starts_with("x/features.json: invalid JSON"), "{e}");
    }

    #[test]
    fn half_floats() {
        assert_eq!(f16_to_f32(0x3C00), 1.0);
        assert_eq!(f16_to_f32(0xC000), -2.0);
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24));
        assert_eq!(f16_to_f32(0x7C00), f32::INFINITY);
    }
}
