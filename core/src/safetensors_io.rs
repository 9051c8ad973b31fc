//! Thin typed layer over the `safetensors` crate: named arrays of f32, i64 or
//! u8 plus string metadata, in the format PyTorch's and numpy's safetensors
//! loaders read. Used for network weights and for demonstration files.

use std::collections::HashMap;

use safetensors::SafeTensorError;
use safetensors::tensor::{Dtype, Metadata, SafeTensors, TensorView};

/// A safetensors buffer that cannot be parsed or written, or an array or
/// metadata entry that is not there as asked.
#[derive(Debug, thiserror::Error)]
pub enum TensorFileError {
    /// The bytes are not a valid safetensors file (or could not be
    /// serialized into one), as the safetensors crate says.
    #[error("not a safetensors file: {0}")]
    Format(String),
    /// An array is missing or of another dtype (reading), or its data does
    /// not fit its shape (writing).
    #[error("tensor '{name}': {message}")]
    Tensor {
        /// The array's name.
        name: String,
        /// What is wrong with it.
        message: String,
    },
    /// Reading the file failed (after its header: it shrank, or the disk).
    #[error("cannot read the file: {0}")]
    Read(std::io::Error),
    /// A metadata entry is missing.
    #[error("metadata '{key}': {message}")]
    Metadata {
        /// The entry's key.
        key: String,
        /// What is wrong with it (`missing`).
        message: String,
    },
}

/// One named array to write.
pub enum Array<'a> {
    /// Written with dtype F32 (little-endian).
    F32(&'a [f32]),
    /// Written with dtype I64 (little-endian): indices and counts.
    I64(&'a [i64]),
    /// Written with dtype U8: flags.
    U8(&'a [u8]),
}

/// Writes `arrays` (name, shape, data) and `metadata` to safetensors bytes.
pub fn encode(arrays: &[(&str, Vec<usize>, Array<'_>)], metadata: HashMap<String, String>) -> Result<Vec<u8>, TensorFileError> {
    let mut owned: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::with_capacity(arrays.len());
    for (name, shape, data) in arrays {
        let (dtype, bytes): (Dtype, Vec<u8>) = match data {
            Array::F32(v) => (Dtype::F32, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
            Array::I64(v) => (Dtype::I64, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
            Array::U8(v) => (Dtype::U8, v.to_vec()),
        };
        owned.push((name.to_string(), dtype, shape.clone(), bytes));
    }
    let views = owned
        .iter()
        .map(|(name, dtype, shape, bytes)| {
            TensorView::new(*dtype, shape.clone(), bytes)
                .map(|v| (name.clone(), v))
                .map_err(|e| TensorFileError::Tensor { name: name.clone(), message: e.to_string() })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let metadata = if metadata.is_empty() { None } else { Some(metadata) };
    let bytes = safetensors::serialize(views, metadata).map_err(|e| TensorFileError::Format(e.to_string()))?;
    Ok(canonical_header(bytes))
}

/// The same file with its JSON header's keys in sorted order: the
/// safetensors crate writes the metadata in a HashMap's (random) order, so
/// two identical networks would otherwise give files with different bytes,
/// and different SHA-256 in a job's artifact index.
fn canonical_header(bytes: Vec<u8>) -> Vec<u8> {
    let Some(len) = bytes.get(..8).map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize) else { return bytes };
    let Some(header) = bytes.get(8..8 + len).and_then(|h| serde_json::from_slice::<serde_json::Value>(h).ok()) else { return bytes };
    // serde_json's maps are sorted; the format pads the header with spaces
    // to a multiple of 8 bytes.
    let mut text = serde_json::to_string(&header).expect("JSON values serialize");
    while text.len() % 8 != 0 {
        text.push(' ');
    }
    let mut out = Vec::with_capacity(bytes.len() + 8);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(&bytes[8 + len..]);
    out
}

/// A parsed safetensors file with typed, checked accessors: a buffer in
/// memory, or a file on disk whose header alone is read when it is opened
/// and whose arrays are read when asked for (a large upload is then never
/// held whole: docs/DEMOS.md, "What demos cost in memory").
pub struct TensorFile<'a> {
    backing: Backing<'a>,
    metadata: HashMap<String, String>,
}

enum Backing<'a> {
    Memory(SafeTensors<'a>),
    Disk {
        file: std::fs::File,
        /// Where the arrays' data begins (after the length and the header).
        data_start: u64,
        header: Metadata,
    },
}

/// Where an array's bytes are: a slice of the buffer, or a range of the file.
pub enum Region<'s> {
    /// In the parsed buffer.
    Memory(&'s [u8]),
    /// `len` bytes of `file` from `offset`.
    Disk {
        /// The open file.
        file: &'s std::fs::File,
        /// The array's first byte in the file.
        offset: u64,
        /// The array's length in bytes.
        len: usize,
    },
}

/// Bytes read from a disk region at a time: a column read row range by row
/// range costs one such window, not the array.
const WINDOW: usize = 1 << 20;

/// Reads ranges of a [`Region`], from a window of the file that moves
/// forward as ranges are asked for (rows are asked for in order).
pub struct RegionReader<'s> {
    region: Region<'s>,
    window: Vec<u8>,
    window_start: usize,
}

impl<'s> RegionReader<'s> {
    /// A reader of `region`.
    pub fn new(region: Region<'s>) -> Self {
        Self { region, window: Vec::new(), window_start: 0 }
    }

    /// The region's bytes `range` (which the caller keeps inside the
    /// region: its shape was checked); an error if the file cannot be read.
    pub fn bytes(&mut self, range: std::ops::Range<usize>) -> Result<&[u8], TensorFileError> {
        match self.region {
            Region::Memory(bytes) => Ok(&bytes[range]),
            Region::Disk { file, offset, len } => {
                let inside = range.start >= self.window_start && range.end <= self.window_start + self.window.len();
                if !inside {
                    use std::os::unix::fs::FileExt;
                    let end = len.min(range.start + WINDOW.max(range.len()));
                    self.window.resize(end - range.start, 0);
                    file.read_exact_at(&mut self.window, offset + range.start as u64).map_err(TensorFileError::Read)?;
                    self.window_start = range.start;
                }
                Ok(&self.window[range.start - self.window_start..range.end - self.window_start])
            }
        }
    }
}

impl<'a> TensorFile<'a> {
    /// Parses `bytes` as a safetensors file ([`TensorFileError::Format`] if
    /// they are not one); arrays are read from `bytes` when asked for.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, TensorFileError> {
        let tensors = SafeTensors::deserialize(bytes).map_err(|e| TensorFileError::Format(e.to_string()))?;
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| TensorFileError::Format(e.to_string()))?;
        Ok(Self { backing: Backing::Memory(tensors), metadata: meta.metadata().clone().unwrap_or_default() })
    }

    /// Opens the safetensors file `file` and checks its header as
    /// [`TensorFile::parse`] does (offsets, sizes, the file's length);
    /// arrays are read from the file when asked for.
    pub fn open(mut file: std::fs::File) -> Result<TensorFile<'static>, TensorFileError> {
        use std::io::Read;
        let format = |e: SafeTensorError| TensorFileError::Format(e.to_string());
        let file_len = file.metadata().map_err(TensorFileError::Read)?.len();
        let mut n = [0u8; 8];
        file.read_exact(&mut n).map_err(|_| format(SafeTensorError::HeaderTooSmall))?;
        let n = u64::from_le_bytes(n);
        // The safetensors crate's own bound on a header (100 MB).
        if n > 100_000_000 {
            return Err(format(SafeTensorError::HeaderTooLarge));
        }
        if n + 8 > file_len {
            return Err(format(SafeTensorError::InvalidHeaderLength));
        }
        let mut header = vec![0u8; n as usize];
        file.read_exact(&mut header).map_err(TensorFileError::Read)?;
        let text = std::str::from_utf8(&header).map_err(|e| format(SafeTensorError::InvalidHeader(e)))?;
        // Deserializing a Metadata validates it (offsets contiguous, sizes
        // those of the shapes), as parsing a buffer does.
        let header: Metadata = serde_json::from_str(text).map_err(|e| format(SafeTensorError::InvalidHeaderDeserialization(e)))?;
        if header.data_len() as u64 + 8 + n != file_len {
            return Err(format(SafeTensorError::MetadataIncompleteBuffer));
        }
        let metadata = header.metadata().clone().unwrap_or_default();
        Ok(TensorFile { backing: Backing::Disk { file, data_start: 8 + n, header }, metadata })
    }

    /// The names of all arrays, in no particular order.
    pub fn names(&self) -> Vec<String> {
        match &self.backing {
            Backing::Memory(tensors) => tensors.names().into_iter().map(String::from).collect(),
            Backing::Disk { header, .. } => header.tensors().into_keys().collect(),
        }
    }

    /// The metadata string under `key`; [`TensorFileError::Metadata`] if
    /// the file has none.
    pub fn metadata(&self, key: &str) -> Result<&str, TensorFileError> {
        self.metadata.get(key).map(String::as_str).ok_or_else(|| TensorFileError::Metadata { key: key.into(), message: "missing".into() })
    }

    fn missing(name: &str) -> TensorFileError {
        TensorFileError::Tensor { name: name.into(), message: "missing".into() }
    }

    /// Array `name`'s dtype, shape and where its bytes are.
    fn locate(&self, name: &str) -> Result<(Dtype, Vec<usize>, Region<'_>), TensorFileError> {
        match &self.backing {
            Backing::Memory(tensors) => {
                let view = tensors.tensor(name).map_err(|_| Self::missing(name))?;
                Ok((view.dtype(), view.shape().to_vec(), Region::Memory(view.data())))
            }
            Backing::Disk { file, data_start, header } => {
                let info = header.info(name).ok_or_else(|| Self::missing(name))?;
                let (start, end) = info.data_offsets;
                Ok((info.dtype, info.shape.clone(), Region::Disk { file, offset: data_start + start as u64, len: end - start }))
            }
        }
    }

    fn view(&self, name: &str, dtype: Dtype) -> Result<(Vec<usize>, Region<'_>), TensorFileError> {
        let (found, shape, region) = self.locate(name)?;
        if found != dtype {
            return Err(TensorFileError::Tensor { name: name.into(), message: format!("dtype {found:?}, expected {dtype:?}") });
        }
        Ok((shape, region))
    }

    /// The shape of array `name`, whatever its dtype.
    pub fn shape(&self, name: &str) -> Result<Vec<usize>, TensorFileError> {
        Ok(self.locate(name)?.1)
    }

    /// An f32 array's shape and where its little-endian bytes are, not
    /// read yet (a reader that splits a large array need not hold it twice).
    pub fn f32_region(&self, name: &str) -> Result<(Vec<usize>, Region<'_>), TensorFileError> {
        self.view(name, Dtype::F32)
    }

    /// [`TensorFile::f32_region`] of an i64 array.
    pub fn i64_region(&self, name: &str) -> Result<(Vec<usize>, Region<'_>), TensorFileError> {
        self.view(name, Dtype::I64)
    }

    /// [`TensorFile::f32_region`] of a u8 array.
    pub fn u8_region(&self, name: &str) -> Result<(Vec<usize>, Region<'_>), TensorFileError> {
        self.view(name, Dtype::U8)
    }

    /// All bytes of array `name` of `dtype`, with its shape.
    fn read_all(&self, name: &str, dtype: Dtype) -> Result<(Vec<usize>, Vec<u8>), TensorFileError> {
        let (shape, region) = self.view(name, dtype)?;
        let len = match region {
            Region::Memory(bytes) => bytes.len(),
            Region::Disk { len, .. } => len,
        };
        let bytes = RegionReader::new(region).bytes(0..len)?.to_vec();
        Ok((shape, bytes))
    }

    /// An f32 array's shape and values (copied); an error if it is missing
    /// or of another dtype.
    pub fn f32(&self, name: &str) -> Result<(Vec<usize>, Vec<f32>), TensorFileError> {
        let (shape, bytes) = self.read_all(name, Dtype::F32)?;
        let data = bytes.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("chunks_exact(4) gives 4 bytes"))).collect();
        Ok((shape, data))
    }

    /// [`TensorFile::f32`] of an i64 array.
    pub fn i64(&self, name: &str) -> Result<(Vec<usize>, Vec<i64>), TensorFileError> {
        let (shape, bytes) = self.read_all(name, Dtype::I64)?;
        let data = bytes.chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().expect("chunks_exact(8) gives 8 bytes"))).collect();
        Ok((shape, data))
    }

    /// [`TensorFile::f32`] of a u8 array.
    pub fn u8(&self, name: &str) -> Result<(Vec<usize>, Vec<u8>), TensorFileError> {
        self.read_all(name, Dtype::U8)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let f = [1.5f32, -2.0, 3.25, 0.0];
        let i = [7i64, -9];
        let mut meta = HashMap::new();
        meta.insert("k".to_string(), "v".to_string());
        let bytes = encode(&[("a", vec![2, 2], Array::F32(&f)), ("b", vec![2], Array::I64(&i))], meta).unwrap();
        let file = TensorFile::parse(&bytes).unwrap();
        assert_eq!(file.f32("a").unwrap(), (vec![2, 2], f.to_vec()));
        assert_eq!(file.i64("b").unwrap(), (vec![2], i.to_vec()));
        assert_eq!(file.metadata("k").unwrap(), "v");
        assert!(file.f32("b").is_err());
        assert!(file.f32("c").unwrap_err().to_string().contains("'c'"));
        assert!(TensorFile::parse(b"garbage").is_err());
    }

    #[test]
    fn the_same_contents_give_the_same_bytes() {
        let f = [1.0f32, 2.0];
        let encoded = |keys: &[&str]| {
            let meta: HashMap<String, String> = keys.iter().map(|k| (k.to_string(), format!("value of {k}"))).collect();
            encode(&[("w", vec![2], Array::F32(&f)), ("b", vec![2], Array::F32(&f))], meta).unwrap()
        };
        let first = encoded(&["format", "arch", "env_id", "x", "y", "z"]);
        for _ in 0..20 {
            assert_eq!(encoded(&["z", "y", "x", "env_id", "arch", "format"]), first, "whatever the HashMap's order");
        }
        let file = TensorFile::parse(&first).unwrap();
        assert_eq!(file.metadata("arch").unwrap(), "value of arch");
        assert_eq!(file.f32("b").unwrap(), (vec![2], f.to_vec()));
    }
}
