//! Minimal NumPy `.npy`/`.npz` reading and writing (little-endian, C order), for trajectory
//! records (`play --record`) and the golden fixtures the tests compare against.

use std::collections::HashMap;
use std::io::{Read, Seek, Write};
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum NpyError {
    #[error("cannot access {path}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not a valid npz archive: {msg}")]
    Zip { path: String, msg: String },
    #[error("{0}: malformed .npy header")]
    Header(String),
    #[error("array '{name}' has dtype {found}, expected {expected}")]
    Dtype {
        name: String,
        found: String,
        expected: &'static str,
    },
    #[error("npz has no array named '{0}'")]
    Missing(String),
    #[error("{0}")]
    Shape(String),
}

/// An element type that can be stored in `.npy`.
pub trait Element: Copy + Default {
    const DESCR: &'static str;
    fn write_le(v: &[Self], out: &mut Vec<u8>);
    fn read_le(b: &[u8]) -> Vec<Self>;
}

macro_rules! element {
    ($t:ty, $d:expr) => {
        impl Element for $t {
            const DESCR: &'static str = $d;
            fn write_le(v: &[Self], out: &mut Vec<u8>) {
                out.reserve(v.len() * std::mem::size_of::<$t>());
                for x in v {
                    out.extend_from_slice(&x.to_le_bytes());
                }
            }
            fn read_le(b: &[u8]) -> Vec<Self> {
                b.chunks_exact(std::mem::size_of::<$t>())
                    .map(|c| <$t>::from_le_bytes(c.try_into().expect("chunk size")))
                    .collect()
            }
        }
    };
}
element!(u8, "|u1");
element!(i32, "<i4");
element!(i64, "<i8");
element!(u32, "<u4");
element!(f32, "<f4");
element!(f64, "<f8");

/// The `.npy` header (magic, version 1.0, padded dict) of an array of `T` with `shape`.
fn header<T: Element>(shape: &[usize]) -> Vec<u8> {
    let shape_s = match shape.len() {
        1 => format!("({},)", shape[0]),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {}, }}",
        T::DESCR,
        shape_s
    );
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out
}

/// Write one array as `.npy` to `w`, streaming: the data goes out in chunks of at most 1 MiB,
/// so a 700 MB replay snapshot never exists twice in memory.
pub fn write_npy<T: Element>(
    w: &mut impl Write,
    data: &[T],
    shape: &[usize],
) -> std::io::Result<()> {
    assert_eq!(
        data.len(),
        shape.iter().product::<usize>(),
        "shape/data mismatch"
    );
    w.write_all(&header::<T>(shape))?;
    let per_chunk = (1 << 20) / std::mem::size_of::<T>().max(1);
    let mut buf = Vec::with_capacity(1 << 20);
    for chunk in data.chunks(per_chunk.max(1)) {
        buf.clear();
        T::write_le(chunk, &mut buf);
        w.write_all(&buf)?;
    }
    Ok(())
}

/// Encode one array as `.npy` bytes.
pub fn encode<T: Element>(data: &[T], shape: &[usize]) -> Vec<u8> {
    let mut out = Vec::with_capacity(128 + std::mem::size_of_val(data));
    write_npy(&mut out, data, shape).expect("writing into memory cannot fail");
    out
}

/// A decoded array: dtype string, shape and raw little-endian bytes.
#[derive(Clone, Debug)]
pub struct Array {
    pub descr: String,
    pub shape: Vec<usize>,
    pub bytes: Vec<u8>,
}

impl Array {
    pub fn to_vec<T: Element>(&self, name: &str) -> Result<Vec<T>, NpyError> {
        if self.descr != T::DESCR {
            return Err(NpyError::Dtype {
                name: name.into(),
                found: self.descr.clone(),
                expected: T::DESCR,
            });
        }
        Ok(T::read_le(&self.bytes))
    }
}

/// Decode `.npy` bytes.
pub fn decode(name: &str, b: &[u8]) -> Result<Array, NpyError> {
    let bad = || NpyError::Header(name.into());
    if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
        return Err(bad());
    }
    let (hlen, start) = match b[6] {
        1 => (u16::from_le_bytes([b[8], b[9]]) as usize, 10),
        _ => (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12),
    };
    let header =
        std::str::from_utf8(b.get(start..start + hlen).ok_or_else(bad)?).map_err(|_| bad())?;
    let field = |key: &str| -> Option<&str> {
        let i = header.find(key)? + key.len();
        Some(header[i..].trim_start_matches([':', ' ']))
    };
    let descr = field("'descr'")
        .and_then(|s| s.strip_prefix('\''))
        .and_then(|s| s.split('\'').next())
        .ok_or_else(bad)?;
    if field("'fortran_order'").is_some_and(|s| s.starts_with("True")) {
        return Err(bad());
    }
    let shape_s = field("'shape'")
        .and_then(|s| s.strip_prefix('('))
        .and_then(|s| s.split(')').next())
        .ok_or_else(bad)?;
    let shape: Vec<usize> = shape_s
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    Ok(Array {
        descr: descr.to_string(),
        shape,
        bytes: b[start + hlen..].to_vec(),
    })
}

/// Writes named arrays into a `.npz` (deflate-compressed zip) file.
pub struct NpzWriter<W: Write + Seek> {
    zip: zip::ZipWriter<W>,
}

/// An `.npz` file that appears at its path only when complete ([`NpzFile::finish`]); until
/// then an older file of that name is untouched.
pub struct NpzFile {
    w: NpzWriter<std::fs::File>,
    staged: crate::output::Staged,
}

impl NpzWriter<std::fs::File> {
    /// Start writing `path` atomically.
    pub fn create(path: &Path) -> Result<NpzFile, NpyError> {
        let staged = crate::output::Staged::new(path);
        let f = std::fs::File::create(staged.tmp()).map_err(|e| NpyError::Io {
            path: path.display().to_string(),
            source: e,
        })?;
        Ok(NpzFile {
            w: NpzWriter {
                zip: zip::ZipWriter::new(f),
            },
            staged,
        })
    }
}

impl NpzFile {
    pub fn add<T: Element>(
        &mut self,
        name: &str,
        data: &[T],
        shape: &[usize],
    ) -> Result<(), NpyError> {
        self.w.add(name, data, shape)
    }

    /// Finish the archive and publish it.
    pub fn finish(self) -> Result<(), NpyError> {
        let path = self.staged.dest().display().to_string();
        let f = self.w.finish()?;
        drop(f);
        self.staged
            .commit()
            .map_err(|e| NpyError::Io { path, source: e })
    }
}

impl<W: Write + Seek> NpzWriter<W> {
    pub fn add<T: Element>(
        &mut self,
        name: &str,
        data: &[T],
        shape: &[usize],
    ) -> Result<(), NpyError> {
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated)
            .large_file(true);
        let err = |m: String| NpyError::Zip {
            path: name.into(),
            msg: m,
        };
        self.zip
            .start_file(format!("{name}.npy"), opts)
            .map_err(|e| err(e.to_string()))?;
        write_npy(&mut self.zip, data, shape).map_err(|e| err(e.to_string()))
    }
    pub fn finish(self) -> Result<W, NpyError> {
        self.zip.finish().map_err(|e| NpyError::Zip {
            path: "npz".into(),
            msg: e.to_string(),
        })
    }
}

/// Read every array of a `.npz` file.
pub fn read_npz(path: &Path) -> Result<HashMap<String, Array>, NpyError> {
    let p = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|e| NpyError::Io {
        path: p.clone(),
        source: e,
    })?;
    let mut z = zip::ZipArchive::new(f).map_err(|e| NpyError::Zip {
        path: p.clone(),
        msg: e.to_string(),
    })?;
    let mut out = HashMap::new();
    for i in 0..z.len() {
        let mut file = z.by_index(i).map_err(|e| NpyError::Zip {
            path: p.clone(),
            msg: e.to_string(),
        })?;
        let name = file
            .name()
            .map_err(|e| NpyError::Zip {
                path: p.clone(),
                msg: e.to_string(),
            })?
            .trim_end_matches(".npy")
            .to_string();
        let mut buf = Vec::new();
        file.read_to_end(&mut buf).map_err(|e| NpyError::Io {
            path: p.clone(),
            source: e,
        })?;
        out.insert(name.clone(), decode(&name, &buf)?);
    }
    Ok(out)
}

/// Look up an array by name and convert it.
pub fn get<T: Element>(
    arrays: &HashMap<String, Array>,
    name: &str,
) -> Result<(Vec<T>, Vec<usize>), NpyError> {
    let a = arrays
        .get(name)
        .ok_or_else(|| NpyError::Missing(name.into()))?;
    Ok((a.to_vec(name)?, a.shape.clone()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_64_aligned_and_roundtrips() {
        let b = encode(&[1i32, -2, 3, 4, 5, 6], &[2, 3]);
        assert_eq!(&b[..8], b"\x93NUMPY\x01\x00");
        let hlen = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        let a = decode("x", &b).unwrap();
        assert_eq!(a.shape, vec![2, 3]);
        assert_eq!(a.to_vec::<i32>("x").unwrap(), vec![1, -2, 3, 4, 5, 6]);
        assert!(a.to_vec::<u8>("x").is_err());
        let b1 = encode(&[7u8], &[1]);
        assert!(String::from_utf8_lossy(&b1).contains("'shape': (1,)"));
    }

    #[test]
    fn npz_roundtrip() {
        let dir = std::env::temp_dir().join(format!("npz-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("t.npz");
        let mut w = NpzWriter::create(&p).unwrap();
        w.add("a", &[1.5f32, 2.5], &[2]).unwrap();
        w.add("b", &[9u8; 12], &[3, 4]).unwrap();
        w.finish().unwrap();
        let m = read_npz(&p).unwrap();
        assert_eq!(get::<f32>(&m, "a").unwrap().0, vec![1.5, 2.5]);
        assert_eq!(get::<u8>(&m, "b").unwrap().1, vec![3, 4]);
        assert!(matches!(get::<u8>(&m, "c"), Err(NpyError::Missing(_))));
    }

    #[test]
    fn arrays_larger_than_a_chunk_stream_through_unchanged() {
        // 3 MB of f64 spans three 1 MiB chunks and a partial one.
        let xs: Vec<f64> = (0..393_217).map(|i| i as f64 * 0.5 - 7.0).collect();
        let b = encode(&xs, &[xs.len()]);
        assert_eq!(decode("x", &b).unwrap().to_vec::<f64>("x").unwrap(), xs);
        let dir = std::env::temp_dir().join(format!("npz-big-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("big.npz");
        let mut w = NpzWriter::create(&p).unwrap();
        w.add("x", &xs, &[xs.len()]).unwrap();
        w.finish().unwrap();
        assert_eq!(get::<f64>(&read_npz(&p).unwrap(), "x").unwrap().0, xs);
        std::fs::remove_dir_all(dir).ok();
    }
}
