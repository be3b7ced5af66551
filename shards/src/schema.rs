//! Column layout of a shard (docs/shards.md "Rows and columns"): Episode → Arrow schema and rows, and
//! rows → Episode again. The writer and the reader share these functions, so the round trip is exact.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, AsArray, BooleanArray, FixedSizeListArray, Float32Array, Int64Array, LargeBinaryArray, RecordBatch,
    StringArray,
};
use arrow::datatypes::{DataType, Field, Float32Type, Int64Type, Schema, SchemaRef};

use crate::episode::{Camera, Episode, Feature, ImageFormat, Scope, Values};
use crate::error::{Error, Result};

pub const DATASET: &str = "dataset";
pub const EPISODE_INDEX: &str = "episode_index";
pub const FRAME_INDEX: &str = "frame_index";
pub const TIMESTAMP: &str = "timestamp";
pub const TASK: &str = "task";
pub const ACTION: &str = "action";
pub const STATE: &str = "observation.state";
/// `observation.images.<camera>`: encoded frames.
pub const IMAGE_PREFIX: &str = "observation.images.";
/// `observation.masks.<camera>`: ground-truth instance-mask PNGs.
pub const MASK_PREFIX: &str = "observation.masks.";
/// Width of the standardized action.
pub const ACTION_DIM: usize = 7;
/// The columns every shard starts with, in this order.
pub const STANDARD_COLUMNS: [&str; 7] = [DATASET, EPISODE_INDEX, FRAME_INDEX, TIMESTAMP, TASK, ACTION, STATE];

/// Field metadata keys (docs/shards.md).
pub const META_SOURCE_KEY: &str = "spotlight.source_key";
pub const META_SHAPE: &str = "spotlight.shape";
pub const META_SCOPE: &str = "spotlight.scope";
pub const META_IMAGE_FORMAT: &str = "spotlight.image_format";

/// Column name of camera `name`'s frames.
pub fn image_column(camera: &str) -> String {
    format!("{IMAGE_PREFIX}{camera}")
}

/// Column name of camera `name`'s masks.
pub fn mask_column(camera: &str) -> String {
    format!("{MASK_PREFIX}{camera}")
}

fn list_of(item: DataType, n: usize) -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new_list_field(item, false)), n as i32)
}

fn shape_meta(shape: &[usize]) -> String {
    serde_json::Value::from(shape.to_vec()).to_string()
}

fn bad_ep(ep: &Episode, reason: impl Into<String>) -> Error {
    Error::BadEpisode { dataset: ep.dataset.clone(), episode: ep.episode_index, reason: reason.into() }
}

fn scalar_type(v: &Values) -> DataType {
    match v {
        Values::F32(_) => DataType::Float32,
        Values::I64(_) => DataType::Int64,
        Values::Bool(_) => DataType::Boolean,
        Values::Str(_) => DataType::Utf8,
        Values::Bytes(_) => DataType::LargeBinary,
    }
}

fn image_field(name: String, cam: &Camera, ep: &Episode) -> Result<Field> {
    let first = cam.frames.first().ok_or_else(|| bad_ep(ep, format!("camera `{}` has no frames", cam.name)))?;
    let fmt = ImageFormat::sniff(first)
        .ok_or_else(|| bad_ep(ep, format!("`{name}` frame 0 is neither JPEG nor PNG (magic bytes)")))?;
    let fmt = match fmt {
        ImageFormat::Jpeg => "jpeg",
        ImageFormat::Png => "png",
    };
    Ok(Field::new(name, DataType::LargeBinary, false)
        .with_metadata(HashMap::from([(META_IMAGE_FORMAT.to_string(), fmt.to_string())])))
}

/// Checks an episode's internal consistency (every length against T and its shape).
pub(crate) fn validate(ep: &Episode) -> Result<()> {
    let t = ep.len();
    if t == 0 {
        return Err(bad_ep(ep, "episode has no steps"));
    }
    if ep.action.len() != t * ACTION_DIM {
        return Err(bad_ep(ep, format!("action has {} values, expected T×7 = {}", ep.action.len(), t * ACTION_DIM)));
    }
    if ep.state.len() != t * ep.state_dim {
        return Err(bad_ep(ep, format!("state has {} values, expected T×{} = {}", ep.state.len(), ep.state_dim, t * ep.state_dim)));
    }
    if !(ep.fps.is_finite() && ep.fps > 0.0) {
        return Err(bad_ep(ep, format!("fps must be positive, got {}", ep.fps)));
    }
    let mut names: HashSet<String> = STANDARD_COLUMNS.iter().map(|s| s.to_string()).collect();
    let mut claim = |name: String| {
        if names.insert(name.clone()) { Ok(()) } else { Err(bad_ep(ep, format!("column `{name}` appears twice"))) }
    };
    for (prefix, cams) in [(IMAGE_PREFIX, &ep.cameras), (MASK_PREFIX, &ep.masks)] {
        for cam in cams {
            if cam.name.is_empty() {
                return Err(bad_ep(ep, format!("a `{prefix}*` camera has an empty name")));
            }
            if cam.frames.len() != t {
                return Err(bad_ep(ep, format!("`{prefix}{}` has {} frames, episode has {t} steps", cam.name, cam.frames.len())));
            }
            claim(format!("{prefix}{}", cam.name))?;
        }
    }
    for f in &ep.extra {
        if f.name.is_empty() {
            return Err(bad_ep(ep, "a feature has an empty name"));
        }
        claim(f.name.clone())?;
        let block: usize = f.shape.iter().product();
        let want = match f.scope {
            Scope::Step => t * block,
            Scope::Episode => block,
        };
        if f.values.len() != want {
            return Err(bad_ep(ep, format!("feature `{}` ({:?} scope, shape {:?}) has {} values, expected {want}", f.name, f.scope, f.shape, f.values.len())));
        }
    }
    Ok(())
}

/// The Arrow schema an episode produces (field metadata included; no file metadata).
pub(crate) fn episode_schema(ep: &Episode) -> Result<Schema> {
    let mut fields = vec![
        Field::new(DATASET, DataType::Utf8, false),
        Field::new(EPISODE_INDEX, DataType::Int64, false),
        Field::new(FRAME_INDEX, DataType::Int64, false),
        Field::new(TIMESTAMP, DataType::Float32, false),
        Field::new(TASK, DataType::Utf8, false),
        Field::new(ACTION, list_of(DataType::Float32, ACTION_DIM), false)
            .with_metadata(HashMap::from([(META_SHAPE.to_string(), shape_meta(&[ACTION_DIM]))])),
        Field::new(STATE, list_of(DataType::Float32, ep.state_dim), false)
            .with_metadata(HashMap::from([(META_SHAPE.to_string(), shape_meta(&[ep.state_dim]))])),
    ];
    for cam in &ep.cameras {
        fields.push(image_field(image_column(&cam.name), cam, ep)?);
    }
    for cam in &ep.masks {
        fields.push(image_field(mask_column(&cam.name), cam, ep)?);
    }
    for f in &ep.extra {
        let item = scalar_type(&f.values);
        let dt = if f.shape.is_empty() { item } else { list_of(item, f.shape.iter().product()) };
        let scope = match f.scope {
            Scope::Step => "step",
            Scope::Episode => "episode",
        };
        fields.push(Field::new(&f.name, dt, false).with_metadata(HashMap::from([
            (META_SOURCE_KEY.to_string(), f.source_key()),
            (META_SHAPE.to_string(), shape_meta(&f.shape)),
            (META_SCOPE.to_string(), scope.to_string()),
        ])));
    }
    Ok(Schema::new(fields))
}

/// Compares an episode's schema with the shard's; names the first differing column.
pub(crate) fn check_same_schema(url: &str, shard: &Schema, ep: &Episode, ep_schema: &Schema) -> Result<()> {
    let mismatch = |column: &str, reason: String| Error::SchemaMismatch {
        url: url.to_string(),
        episode: ep.episode_index,
        column: column.to_string(),
        reason,
    };
    for (i, g) in shard.fields().iter().enumerate() {
        match ep_schema.fields().get(i) {
            Some(f) if f.name() == g.name() => {
                if f.data_type() != g.data_type() {
                    return Err(mismatch(f.name(), format!("type {} vs shard type {}", f.data_type(), g.data_type())));
                }
                if f.metadata() != g.metadata() {
                    return Err(mismatch(f.name(), format!("metadata {:?} vs shard {:?}", f.metadata(), g.metadata())));
                }
            }
            _ => {
                let reason = match ep_schema.index_of(g.name()) {
                    Ok(at) => format!("at position {at} in this episode, {i} in the shard (columns keep their order)"),
                    Err(_) => "missing from this episode".to_string(),
                };
                return Err(mismatch(g.name(), reason));
            }
        }
    }
    if let Some(f) = ep_schema.fields().get(shard.fields().len()) {
        return Err(mismatch(f.name(), "not in the shard, whose schema comes from its first episode".into()));
    }
    Ok(())
}

fn flat_array(v: &Values) -> ArrayRef {
    match v {
        Values::F32(x) => Arc::new(Float32Array::from(x.clone())),
        Values::I64(x) => Arc::new(Int64Array::from(x.clone())),
        Values::Bool(x) => Arc::new(BooleanArray::from(x.clone())),
        Values::Str(x) => Arc::new(StringArray::from_iter_values(x)),
        Values::Bytes(x) => Arc::new(LargeBinaryArray::from_iter_values(x.iter().map(|b| b.as_ref()))),
    }
}

/// Episode-level values repeated once per row.
fn repeat(v: &Values, t: usize) -> Values {
    fn rep<T: Clone>(x: &[T], t: usize) -> Vec<T> {
        let mut out = Vec::with_capacity(x.len() * t);
        for _ in 0..t {
            out.extend_from_slice(x);
        }
        out
    }
    match v {
        Values::F32(x) => Values::F32(rep(x, t)),
        Values::I64(x) => Values::I64(rep(x, t)),
        Values::Bool(x) => Values::Bool(rep(x, t)),
        Values::Str(x) => Values::Str(rep(x, t)),
        Values::Bytes(x) => Values::Bytes(rep(x, t)),
    }
}

fn fixed_list(field: &Field, values: ArrayRef, rows: usize, url: &str) -> Result<ArrayRef> {
    let DataType::FixedSizeList(item, n) = field.data_type() else {
        return Ok(values);
    };
    let arr = FixedSizeListArray::try_new_with_length(item.clone(), *n, values, None, rows).map_err(|e| Error::arrow(url, e))?;
    Ok(Arc::new(arr))
}

fn bytes_array(frames: &[bytes::Bytes]) -> ArrayRef {
    Arc::new(LargeBinaryArray::from_iter_values(frames.iter().map(|b| b.as_ref())))
}

/// One episode → one record batch with `schema` (from [`episode_schema`] of this or an earlier episode).
pub(crate) fn episode_batch(url: &str, schema: &SchemaRef, ep: &Episode) -> Result<RecordBatch> {
    let t = ep.len();
    let fields = schema.fields();
    let field = |i: usize| fields.get(i).map(|f| f.as_ref()).ok_or_else(|| Error::shard(url, "schema shorter than the episode"));
    let index = i64::try_from(ep.episode_index).map_err(|_| bad_ep(ep, "episode_index does not fit int64"))?;
    let fps = f64::from(ep.fps);
    let mut cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(std::iter::repeat_n(&ep.dataset, t))),
        Arc::new(Int64Array::from(vec![index; t])),
        Arc::new(Int64Array::from_iter_values(0..t as i64)),
        Arc::new(Float32Array::from_iter_values((0..t).map(|i| (i as f64 / fps) as f32))),
        Arc::new(StringArray::from_iter_values(&ep.task)),
        fixed_list(field(5)?, Arc::new(Float32Array::from(ep.action.clone())), t, url)?,
        fixed_list(field(6)?, Arc::new(Float32Array::from(ep.state.clone())), t, url)?,
    ];
    for cam in ep.cameras.iter().chain(&ep.masks) {
        cols.push(bytes_array(&cam.frames));
    }
    let base = cols.len();
    for (k, f) in ep.extra.iter().enumerate() {
        let values = match f.scope {
            Scope::Step => flat_array(&f.values),
            Scope::Episode => flat_array(&repeat(&f.values, t)),
        };
        cols.push(fixed_list(field(base + k)?, values, t, url)?);
    }
    RecordBatch::try_new(schema.clone(), cols).map_err(|e| Error::arrow(url, e))
}

/// Sniffs every frame of every image column and requires the format recorded in the schema.
pub(crate) fn check_frame_formats(url: &str, schema: &Schema, ep: &Episode) -> Result<()> {
    for (prefix, cams) in [(IMAGE_PREFIX, &ep.cameras), (MASK_PREFIX, &ep.masks)] {
        for cam in cams {
            let name = format!("{prefix}{}", cam.name);
            let want = schema.field_with_name(&name).ok().and_then(|f| f.metadata().get(META_IMAGE_FORMAT).cloned());
            for (i, frame) in cam.frames.iter().enumerate() {
                let got = match ImageFormat::sniff(frame) {
                    Some(ImageFormat::Jpeg) => "jpeg",
                    Some(ImageFormat::Png) => "png",
                    None => return Err(bad_ep(ep, format!("`{name}` frame {i} is neither JPEG nor PNG (magic bytes)"))),
                };
                if want.as_deref() != Some(got) {
                    return Err(Error::SchemaMismatch {
                        url: url.to_string(),
                        episode: ep.episode_index,
                        column: name,
                        reason: format!("frame {i} is {got}, the shard's frames are {}", want.as_deref().unwrap_or("?")),
                    });
                }
            }
        }
    }
    Ok(())
}

/// `datasets` (Hugging Face) features JSON for the file metadata key `huggingface`: image and mask
/// columns as `Image`, everything else as the `Value`/`List` the Arrow type maps to.
pub(crate) fn hf_features(schema: &Schema) -> serde_json::Value {
    fn feature(dt: &DataType, image: bool) -> serde_json::Value {
        use serde_json::json;
        match dt {
            DataType::LargeBinary if image => json!({"_type": "Image"}),
            DataType::FixedSizeList(item, n) => json!({"feature": feature(item.data_type(), false), "length": n, "_type": "List"}),
            other => {
                let dtype = match other {
                    DataType::Utf8 => "string",
                    DataType::Int64 => "int64",
                    DataType::Float32 => "float32",
                    DataType::Boolean => "bool",
                    DataType::LargeBinary => "large_binary",
                    _ => "null",
                };
                json!({"dtype": dtype, "_type": "Value"})
            }
        }
    }
    let mut features = serde_json::Map::new();
    for f in schema.fields() {
        let image = f.name().starts_with(IMAGE_PREFIX) || f.name().starts_with(MASK_PREFIX);
        features.insert(f.name().clone(), feature(f.data_type(), image));
    }
    serde_json::json!({"info": {"features": features}})
}

fn column<'a>(url: &str, batch: &'a RecordBatch, name: &str) -> Result<&'a ArrayRef> {
    batch.column_by_name(name).ok_or_else(|| Error::shard(url, format!("missing column `{name}`")))
}

fn typed<'a, T: 'static>(url: &str, name: &str, a: &'a ArrayRef) -> Result<&'a T> {
    a.as_any().downcast_ref::<T>().ok_or_else(|| Error::shard(url, format!("column `{name}` has type {}", a.data_type())))
}

/// Flattened values of a column (FixedSizeList children or the scalars themselves).
fn column_values(url: &str, name: &str, a: &ArrayRef) -> Result<Values> {
    let flat: &ArrayRef = match a.data_type() {
        DataType::FixedSizeList(..) => a.as_fixed_size_list().values(),
        _ => a,
    };
    Ok(match flat.data_type() {
        DataType::Float32 => Values::F32(flat.as_primitive::<Float32Type>().values().to_vec()),
        DataType::Int64 => Values::I64(flat.as_primitive::<Int64Type>().values().to_vec()),
        DataType::Boolean => Values::Bool(flat.as_boolean().iter().map(|v| v.unwrap_or(false)).collect()),
        DataType::Utf8 => Values::Str(flat.as_string::<i32>().iter().map(|v| v.unwrap_or("").to_string()).collect()),
        DataType::LargeBinary => Values::Bytes(binary_values(flat.as_binary::<i64>())),
        other => return Err(Error::shard(url, format!("column `{name}` has unsupported type {other}"))),
    })
}

fn binary_values(a: &LargeBinaryArray) -> Vec<bytes::Bytes> {
    a.iter().map(|v| bytes::Bytes::copy_from_slice(v.unwrap_or(&[]))).collect()
}

fn parse_shape(url: &str, f: &Field) -> Result<Vec<usize>> {
    let raw = f.metadata().get(META_SHAPE).map(String::as_str).unwrap_or("[]");
    serde_json::from_str(raw).map_err(|e| Error::shard(url, format!("column `{}`: bad `{META_SHAPE}` {raw:?}: {e}", f.name())))
}

/// Rows → episodes (rows of one episode must be contiguous, as in every shard). Columns present in the
/// batch are restored; a projected batch gives episodes with only those parts filled.
pub fn batch_to_episodes(url: &str, batch: &RecordBatch, fps: f32) -> Result<Vec<Episode>> {
    let episode_index = typed::<Int64Array>(url, EPISODE_INDEX, column(url, batch, EPISODE_INDEX)?)?;
    let mut out = Vec::new();
    let mut start = 0;
    let n = batch.num_rows();
    while start < n {
        let id = episode_index.value(start);
        let mut end = start + 1;
        while end < n && episode_index.value(end) == id {
            end += 1;
        }
        out.push(rows_to_episode(url, &batch.slice(start, end - start), id, fps)?);
        start = end;
    }
    Ok(out)
}

fn rows_to_episode(url: &str, rows: &RecordBatch, id: i64, fps: f32) -> Result<Episode> {
    let t = rows.num_rows();
    let schema = rows.schema();
    let mut ep = Episode {
        dataset: String::new(),
        episode_index: u64::try_from(id).map_err(|_| Error::shard(url, format!("negative episode_index {id}")))?,
        fps,
        task: vec![String::new(); t],
        action: Vec::new(),
        state: Vec::new(),
        state_dim: 0,
        cameras: Vec::new(),
        masks: Vec::new(),
        extra: Vec::new(),
    };
    for (field, col) in schema.fields().iter().zip(rows.columns()) {
        let name = field.name().as_str();
        match name {
            DATASET => ep.dataset = typed::<StringArray>(url, name, col)?.value(0).to_string(),
            EPISODE_INDEX | FRAME_INDEX | TIMESTAMP => {}
            TASK => ep.task = typed::<StringArray>(url, name, col)?.iter().map(|v| v.unwrap_or("").to_string()).collect(),
            ACTION | STATE => {
                let Values::F32(v) = column_values(url, name, col)? else {
                    return Err(Error::shard(url, format!("column `{name}` is not float32")));
                };
                if name == ACTION {
                    ep.action = v;
                } else {
                    ep.state_dim = match col.data_type() {
                        DataType::FixedSizeList(_, d) => *d as usize,
                        _ => 1,
                    };
                    ep.state = v;
                }
            }
            _ if field.metadata().contains_key(META_SCOPE) => {
                let shape = parse_shape(url, field)?;
                let scope = match field.metadata().get(META_SCOPE).map(String::as_str) {
                    Some("episode") => Scope::Episode,
                    _ => Scope::Step,
                };
                let mut values = column_values(url, name, col)?;
                if scope == Scope::Episode {
                    values = first_block(values, shape.iter().product());
                }
                ep.extra.push(Feature { name: name.to_string(), shape, scope, values });
            }
            _ => {
                let (list, cam) = if let Some(cam) = name.strip_prefix(IMAGE_PREFIX) {
                    (&mut ep.cameras, cam)
                } else if let Some(cam) = name.strip_prefix(MASK_PREFIX) {
                    (&mut ep.masks, cam)
                } else {
                    return Err(Error::shard(url, format!("column `{name}` is neither standard nor described by `{META_SCOPE}` metadata")));
                };
                let frames = binary_values(typed::<LargeBinaryArray>(url, name, col)?);
                list.push(Camera { name: cam.to_string(), frames });
            }
        }
    }
    Ok(ep)
}

fn first_block(v: Values, n: usize) -> Values {
    match v {
        Values::F32(mut x) => { x.truncate(n); Values::F32(x) }
        Values::I64(mut x) => { x.truncate(n); Values::I64(x) }
        Values::Bool(mut x) => { x.truncate(n); Values::Bool(x) }
        Values::Str(mut x) => { x.truncate(n); Values::Str(x) }
        Values::Bytes(mut x) => { x.truncate(n); Values::Bytes(x) }
    }
}

/// Checks that a shard's schema has the standard columns with their contract types.
pub(crate) fn check_standard(url: &str, schema: &Schema) -> Result<()> {
    type Check = fn(&DataType) -> bool;
    let expect: [(&str, Check); 7] = [
        (DATASET, |d| *d == DataType::Utf8),
        (EPISODE_INDEX, |d| *d == DataType::Int64),
        (FRAME_INDEX, |d| *d == DataType::Int64),
        (TIMESTAMP, |d| *d == DataType::Float32),
        (TASK, |d| *d == DataType::Utf8),
        (ACTION, |d| matches!(d, DataType::FixedSizeList(f, 7) if *f.data_type() == DataType::Float32)),
        (STATE, |d| matches!(d, DataType::FixedSizeList(f, _) if *f.data_type() == DataType::Float32)),
    ];
    for (i, (name, ok)) in expect.iter().enumerate() {
        let f = schema.fields().get(i).ok_or_else(|| Error::shard(url, format!("missing standard column `{name}`")))?;
        if f.name() != name || !ok(f.data_type()) {
            return Err(Error::shard(url, format!("column {i} is `{}`: {}, expected the standard `{name}`", f.name(), f.data_type())));
        }
    }
    for f in schema.fields().iter().skip(STANDARD_COLUMNS.len()) {
        let is_frames = f.name().starts_with(IMAGE_PREFIX) || f.name().starts_with(MASK_PREFIX);
        if is_frames && !f.metadata().contains_key(META_SCOPE) && *f.data_type() != DataType::LargeBinary {
            return Err(Error::shard(url, format!("image column `{}` is {}, expected LargeBinary", f.name(), f.data_type())));
        }
    }
    Ok(())
}
