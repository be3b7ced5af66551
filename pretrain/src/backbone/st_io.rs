//! tch tensors ⇄ safetensors 0.8 files with string metadata, written atomically (temp name, fsync,
//! rename). tch's own `write_safetensors` cannot carry metadata (rust-crates.md §5).

use crate::error::{Error, Result, TorchContext};
use safetensors::{Dtype, SafeTensors, View};
use std::borrow::Cow;
use std::collections::HashMap;
use std::io::Write;
use std::path::Path;
use tch::{Kind, Tensor};

/// A CPU copy of one tensor's bytes.
struct Bytes {
    dtype: Dtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl View for &Bytes {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

fn dtype_of(kind: Kind) -> Result<Dtype> {
    Ok(match kind {
        Kind::Float => Dtype::F32,
        Kind::Half => Dtype::F16,
        Kind::BFloat16 => Dtype::BF16,
        Kind::Double => Dtype::F64,
        Kind::Int64 => Dtype::I64,
        Kind::Int => Dtype::I32,
        Kind::Uint8 => Dtype::U8,
        other => return Err(Error::Invalid(format!("cannot store {other:?} in safetensors here"))),
    })
}

fn kind_of(dtype: Dtype) -> Option<Kind> {
    Some(match dtype {
        Dtype::F32 => Kind::Float,
        Dtype::F16 => Kind::Half,
        Dtype::BF16 => Kind::BFloat16,
        Dtype::F64 => Kind::Double,
        Dtype::I64 => Kind::Int64,
        Dtype::I32 => Kind::Int,
        Dtype::U8 => Kind::Uint8,
        _ => return None,
    })
}

/// Writes `tensors` (any device) + `metadata` to `path` atomically.
pub fn write(path: &Path, tensors: &[(&str, &Tensor)], metadata: HashMap<String, String>) -> Result<()> {
    let mut owned = Vec::with_capacity(tensors.len());
    for (name, t) in tensors {
        let t = t.to_device(tch::Device::Cpu).contiguous();
        let numel = t.numel();
        let mut data = vec![0u8; numel * t.kind().elt_size_in_bytes()];
        t.f_copy_data_u8(&mut data, numel).ctx(|| format!("{}: copying `{name}`", path.display()))?;
        let shape = t.size().iter().map(|&s| s as usize).collect();
        owned.push((name.to_string(), Bytes { dtype: dtype_of(t.kind())?, shape, data }));
    }
    let bytes = safetensors::serialize(owned.iter().map(|(n, b)| (n.as_str(), b)), Some(metadata))
        .map_err(|e| Error::format(path, format!("safetensors: {e}")))?;
    write_atomic(path, &bytes)
}

/// Temp name in the same directory, fsync, rename: a visible file is always complete.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let res = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = res {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    Ok(())
}

/// A whole safetensors file: named CPU tensors + metadata.
pub struct Loaded {
    pub tensors: HashMap<String, Tensor>,
    pub metadata: HashMap<String, String>,
}

impl Loaded {
    pub fn take(&mut self, path: &Path, name: &str) -> Result<Tensor> {
        self.tensors.remove(name).ok_or_else(|| Error::format(path, format!("no tensor `{name}`")))
    }
}

pub fn read(path: &Path) -> Result<Loaded> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    read_metadata_of(path, &bytes).and_then(|metadata| {
        let st = SafeTensors::deserialize(&bytes).map_err(|e| Error::format(path, format!("safetensors: {e}")))?;
        let mut tensors = HashMap::new();
        for (name, view) in st.tensors() {
            let kind = kind_of(view.dtype()).ok_or_else(|| Error::format(path, format!("`{name}`: unsupported dtype {:?}", view.dtype())))?;
            let shape: Vec<i64> = view.shape().iter().map(|&s| s as i64).collect();
            let t = Tensor::f_from_data_size(view.data(), &shape, kind).ctx(|| format!("{}: `{name}`", path.display()))?;
            tensors.insert(name, t);
        }
        Ok(Loaded { tensors, metadata })
    })
}

/// Only the metadata (reads the header, not the tensors).
pub fn read_metadata(path: &Path) -> Result<HashMap<String, String>> {
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    read_metadata_of(path, &read_header(&mut f, path)?)
}

/// The 8-byte length and the JSON header of an open safetensors file.
fn read_header(f: &mut std::fs::File, path: &Path) -> Result<Vec<u8>> {
    use std::io::Read;
    let mut len = [0u8; 8];
    f.read_exact(&mut len).map_err(|e| Error::io(path, e))?;
    let n = u64::from_le_bytes(len);
    if n > 100_000_000 {
        return Err(Error::format(path, format!("safetensors header of {n} bytes")));
    }
    let mut buf = len.to_vec();
    buf.resize(8 + n as usize, 0);
    f.read_exact(&mut buf[8..]).map_err(|e| Error::io(path, e))?;
    Ok(buf)
}

/// Rows (first-dimension slices) of the tensors of one safetensors file, read with positioned reads: the
/// header is parsed once, and random access into a large file touches only the rows asked for. (The
/// safetensors crate parses headers only from a buffer holding the whole file.)
pub struct RowReader {
    path: std::path::PathBuf,
    file: std::fs::File,
    tensors: HashMap<String, RowEntry>,
}

struct RowEntry {
    kind: Kind,
    shape: Vec<i64>,
    /// File offset of the first row.
    start: u64,
    row_bytes: usize,
}

impl RowReader {
    pub fn open(path: &Path) -> Result<Self> {
        let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let header = read_header(&mut file, path)?;
        let entries: HashMap<String, serde_json::Value> =
            serde_json::from_slice(&header[8..]).map_err(|e| Error::format(path, format!("safetensors header: {e}")))?;
        let file_len = file.metadata().map_err(|e| Error::io(path, e))?.len();
        let mut tensors = HashMap::new();
        for (name, v) in entries.into_iter().filter(|(n, _)| n != "__metadata__") {
            let info: safetensors::tensor::TensorInfo = serde_json::from_value(v).map_err(|e| Error::format(path, format!("`{name}`: {e}")))?;
            let kind = kind_of(info.dtype).ok_or_else(|| Error::format(path, format!("`{name}`: unsupported dtype {:?}", info.dtype)))?;
            let (begin, end) = info.data_offsets;
            let rows = info.shape.first().copied().unwrap_or(1).max(1);
            if header.len() as u64 + end as u64 > file_len || end < begin || (end - begin) % rows != 0 {
                return Err(Error::format(path, format!("`{name}`: data offsets {begin}..{end} do not fit the file ({file_len} bytes)")));
            }
            let shape = info.shape.iter().map(|&d| d as i64).collect();
            tensors.insert(name, RowEntry { kind, shape, start: header.len() as u64 + begin as u64, row_bytes: (end - begin) / rows });
        }
        Ok(Self { path: path.to_path_buf(), file, tensors })
    }

    /// `rows` of tensor `name` as a CPU tensor (len(rows), shape[1..]).
    pub fn rows(&self, name: &str, rows: &[i64]) -> Result<Tensor> {
        use std::os::unix::fs::FileExt;
        let e = self.tensors.get(name).ok_or_else(|| Error::format(&self.path, format!("no tensor `{name}`")))?;
        let n = e.shape.first().copied().unwrap_or(1);
        let mut data = vec![0u8; rows.len() * e.row_bytes];
        for (&r, dst) in rows.iter().zip(data.chunks_mut(e.row_bytes.max(1))) {
            if r < 0 || r >= n {
                return Err(Error::format(&self.path, format!("`{name}`: row {r} out of range (0..{n})")));
            }
            self.file.read_exact_at(dst, e.start + r as u64 * e.row_bytes as u64).map_err(|err| Error::io(&self.path, err))?;
        }
        let mut shape = vec![rows.len() as i64];
        shape.extend(e.shape.iter().skip(1));
        Tensor::f_from_data_size(&data, &shape, e.kind).ctx(|| format!("{}: rows of `{name}`", self.path.display()))
    }
}

fn read_metadata_of(path: &Path, bytes: &[u8]) -> Result<HashMap<String, String>> {
    #[derive(serde::Deserialize)]
    struct Header {
        #[serde(rename = "__metadata__", default)]
        metadata: HashMap<String, String>,
    }
    let n = bytes.get(..8).map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as usize).unwrap_or(0);
    let header = bytes.get(8..8 + n).ok_or_else(|| Error::format(path, "truncated safetensors header"))?;
    // Only `__metadata__` is decoded here; tensor entries are ignored by serde.
    let h: Header = serde_json::from_slice(header).map_err(|e| Error::format(path, format!("safetensors header: {e}")))?;
    Ok(h.metadata)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_reader_reads_exactly_the_rows_asked_for() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.safetensors");
        let a = Tensor::arange(4 * 3 * 2, tch::kind::FLOAT_CPU).view([4, 3, 2]).to_kind(Kind::Half);
        let b = Tensor::from_slice(&[7i64, 8, 9, 10]);
        write(&path, &[("a", &a), ("b", &b)], HashMap::from([("k".to_string(), "v".to_string())])).unwrap();
        let r = RowReader::open(&path).unwrap();
        let rows = Tensor::from_slice(&[3i64, 0, 3]);
        assert!(r.rows("a", &[3, 0, 3]).unwrap().equal(&a.index_select(0, &rows)));
        assert!(r.rows("b", &[1]).unwrap().equal(&Tensor::from_slice(&[8i64])));
        let err = r.rows("a", &[4]).unwrap_err().to_string();
        assert!(err.contains("row 4 out of range (0..4)") && err.contains("t.safetensors"), "{err}");
        assert!(r.rows("c", &[0]).unwrap_err().to_string().contains("no tensor `c`"));
        // A truncated file is refused when opened, naming the tensor whose data is missing.
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 4]).unwrap();
        let err = RowReader::open(&path).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains("do not fit the file"), "{err}");
    }
}
