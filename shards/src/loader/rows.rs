//! Reading the rows of one clip and checking them against the index: the clip's T rows must be consecutive
//! frames (at the stride) of the one episode the manifest says lives there.

use std::ops::Range;

use arrow::array::{Array, ArrayRef, AsArray, RecordBatch};
use arrow::datatypes::{Float32Type, Int64Type};

use super::error::{LoaderError, Result};

/// Column names of docs/shards.md.
pub const EPISODE_INDEX: &str = "episode_index";
pub const FRAME_INDEX: &str = "frame_index";
pub const TASK: &str = "task";
pub const ACTION: &str = "action";
pub const STATE: &str = "observation.state";
pub fn image_column(camera: &str) -> String {
    format!("observation.images.{camera}")
}
pub fn mask_column(camera: &str) -> String {
    format!("observation.masks.{camera}")
}

/// Selective row reads from shards: `rows` of the shard at `url`, only `columns`.
pub trait RowSource: Send + Sync {
    fn read_rows(&self, url: &str, rows: Range<usize>, columns: &[String]) -> Result<RecordBatch>;
}

/// The rows of one clip, still encoded.
pub struct ClipRows {
    /// Row of the shard each sampled frame came from (for error messages).
    pub rows: Vec<usize>,
    pub frame_indices: Vec<u64>,
    pub frames: Vec<bytes::Bytes>,
    pub masks: Option<Vec<bytes::Bytes>>,
    pub actions: Vec<f32>,
    pub states: Vec<f32>,
    pub instruction: String,
}

/// What to read for one clip.
pub struct ClipRequest<'a> {
    pub url: &'a str,
    /// Rows spanned by the clip in the shard (`span` rows from the first frame).
    pub rows: Range<usize>,
    pub stride: usize,
    pub episode_index: u64,
    /// `frame_index` of the first frame.
    pub first_frame: u64,
    pub camera: &'a str,
    pub with_masks: bool,
    /// Read the image column (empty `frames` otherwise).
    pub with_frames: bool,
    pub state_dim: usize,
}

/// Reads a clip and checks that every sampled row is the expected frame of the expected episode.
pub fn read_clip(src: &dyn RowSource, req: &ClipRequest) -> Result<ClipRows> {
    let mut columns = vec![
        EPISODE_INDEX.to_string(),
        FRAME_INDEX.to_string(),
        TASK.to_string(),
        ACTION.to_string(),
        STATE.to_string(),
    ];
    if req.with_frames {
        columns.push(image_column(req.camera));
    }
    if req.with_masks {
        columns.push(mask_column(req.camera));
    }
    let batch = src.read_rows(req.url, req.rows.clone(), &columns)?;
    let bad = |reason: String| LoaderError::BadRows {
        url: req.url.to_string(),
        rows: format!("{}..{}", req.rows.start, req.rows.end),
        reason,
    };
    if batch.num_rows() != req.rows.len() {
        return Err(bad(format!("got {} rows, expected {}", batch.num_rows(), req.rows.len())));
    }
    let col = |name: &str| -> Result<&ArrayRef> {
        batch.column_by_name(name).ok_or_else(|| bad(format!("column `{name}` is missing")))
    };
    let type_err = |name: &str, a: &ArrayRef, want: &str| bad(format!("column `{name}` is {}, expected {want}", a.data_type()));
    let ints = |name: &str| -> Result<Vec<i64>> {
        let a = col(name)?;
        let p = a.as_primitive_opt::<Int64Type>().ok_or_else(|| type_err(name, a, "Int64"))?;
        Ok(p.values().to_vec())
    };
    let episodes = ints(EPISODE_INDEX)?;
    let frames = ints(FRAME_INDEX)?;
    let picked: Vec<usize> = (0..req.rows.len()).step_by(req.stride).collect();
    for (k, &i) in picked.iter().enumerate() {
        let want = req.first_frame + (k * req.stride) as u64;
        if episodes[i] != req.episode_index as i64 || frames[i] != want as i64 {
            return Err(bad(format!(
                "row {} holds episode {} frame {}, but the manifest puts episode {} frame {want} there",
                req.rows.start + i, episodes[i], frames[i], req.episode_index
            )));
        }
    }
    let binary = |name: &str| -> Result<Vec<bytes::Bytes>> {
        let a = col(name)?;
        let get = |j: usize| -> Option<bytes::Bytes> {
            if a.is_null(j) {
                return None;
            }
            if let Some(b) = a.as_binary_opt::<i64>() {
                return Some(bytes::Bytes::copy_from_slice(b.value(j)));
            }
            a.as_binary_opt::<i32>().map(|b| bytes::Bytes::copy_from_slice(b.value(j)))
        };
        if a.as_binary_opt::<i64>().is_none() && a.as_binary_opt::<i32>().is_none() {
            return Err(type_err(name, a, "LargeBinary"));
        }
        picked.iter().map(|&j| get(j).ok_or_else(|| bad(format!("column `{name}` is null at row {}", req.rows.start + j)))).collect()
    };
    let floats = |name: &str, width: usize| -> Result<Vec<f32>> {
        let a = col(name)?;
        let l = a.as_fixed_size_list_opt().ok_or_else(|| type_err(name, a, "FixedSizeList<Float32>"))?;
        if l.value_length() as usize != width {
            return Err(bad(format!("column `{name}` has {} values per row, expected {width}", l.value_length())));
        }
        let v = l.values().as_primitive_opt::<Float32Type>().ok_or_else(|| type_err(name, a, "FixedSizeList<Float32>"))?;
        // `value_offset_at` already accounts for slicing (arrow slices the child array).
        let vals = v.values();
        picked.iter().map(|&j| {
            let at = l.value_offset_at(j);
            vals.get(at..at + width).ok_or_else(|| bad(format!("column `{name}` is shorter than its rows")))
        }).collect::<Result<Vec<_>>>().map(|rows| rows.concat())
    };
    let task = col(TASK)?;
    let instruction = if let Some(s) = task.as_string_opt::<i32>() {
        s.value(0).to_string()
    } else if let Some(s) = task.as_string_opt::<i64>() {
        s.value(0).to_string()
    } else {
        return Err(type_err(TASK, task, "Utf8"));
    };
    Ok(ClipRows {
        rows: picked.iter().map(|&j| req.rows.start + j).collect(),
        frame_indices: picked.iter().map(|&j| frames[j] as u64).collect(),
        frames: if req.with_frames { binary(&image_column(req.camera))? } else { Vec::new() },
        masks: if req.with_masks { Some(binary(&mask_column(req.camera))?) } else { None },
        actions: floats(ACTION, 7)?,
        states: floats(STATE, req.state_dim)?,
        instruction,
    })
}
