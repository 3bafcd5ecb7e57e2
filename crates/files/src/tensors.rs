//! f64 tensors and a JSON document in one safetensors file: the container of the synergy
//! file and the checkpoint. The JSON sits in the header's metadata under the key `tvsyn`,
//! where the format's own reader finds its version and configuration; every tensor is
//! little-endian f64, so a file reads back bit for bit on any machine.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

use crate::{write_bytes, Error};

/// The header metadata key of the JSON document.
const METADATA_KEY: &str = "tvsyn";

/// One tensor to write: its name, shape and values (row-major).
pub struct Named<'a> {
    pub name: String,
    pub shape: Vec<usize>,
    pub values: &'a [f64],
}

/// Writes `tensors` and the JSON document `metadata` to `path`, atomically.
pub fn write_tensors(path: &Path, tensors: &[Named], metadata: String) -> Result<(), Error> {
    let bytes: Vec<Vec<u8>> = tensors.iter().map(|t| t.values.iter().flat_map(|v| v.to_le_bytes()).collect()).collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|(t, data)| {
            TensorView::new(Dtype::F64, t.shape.clone(), data)
                .map(|view| (t.name.clone(), view))
                .map_err(|e| Error::format(path, format!("tensor {}: {e}", t.name)))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let info = HashMap::from([(METADATA_KEY.to_string(), metadata)]);
    let data = safetensors::serialize(views, Some(info)).map_err(|e| Error::format(path, e.to_string()))?;
    write_bytes(path, &data)
}

/// A tensor file read back: its JSON document and its tensors by name.
pub struct TensorFile {
    path: PathBuf,
    metadata: String,
    tensors: BTreeMap<String, (Dtype, Vec<usize>, Vec<u8>)>,
}

impl TensorFile {
    /// Reads `path`: refused (a [`Error::Format`] that says why) unless it is safetensors
    /// with a JSON document.
    pub fn read(path: &Path) -> Result<TensorFile, Error> {
        let bytes = std::fs::read(path).map_err(Error::at(path))?;
        let damaged = |e: safetensors::SafeTensorError| Error::format(path, e.to_string());
        let (_, header) = SafeTensors::read_metadata(&bytes).map_err(damaged)?;
        let metadata = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get(METADATA_KEY))
            .ok_or_else(|| Error::format(path, "no tvsyn metadata"))?
            .clone();
        let tensors = SafeTensors::deserialize(&bytes)
            .map_err(damaged)?
            .tensors()
            .into_iter()
            .map(|(name, view)| (name, (view.dtype(), view.shape().to_vec(), view.data().to_vec())))
            .collect();
        Ok(TensorFile { path: path.to_path_buf(), metadata, tensors })
    }

    /// The JSON document.
    pub fn metadata(&self) -> &str {
        &self.metadata
    }

    pub fn contains(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    /// The tensor `name`: its shape and values; refused when it is missing or not f64.
    pub fn tensor(&self, name: &str) -> Result<(Vec<usize>, Vec<f64>), Error> {
        let (dtype, shape, data) =
            self.tensors.get(name).ok_or_else(|| Error::format(&self.path, format!("{name}: no such tensor")))?;
        if *dtype != Dtype::F64 {
            return Err(Error::format(&self.path, format!("{name} is {dtype:?}, not F64")));
        }
        let values = data.chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes"))).collect();
        Ok((shape.clone(), values))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tensors_and_the_document_read_back_exactly_and_a_foreign_file_is_refused() {
        let dir = std::env::temp_dir().join(format!("tvsyn-files-tensors-{}", std::process::id()));
        let path = dir.join("t.safetensors");
        let values = [0.1, -2.5e-300, f64::MAX, 3.0, 0.0, 1.0 / 3.0];
        let tensors = [
            Named { name: "a".into(), shape: vec![2, 3], values: &values },
            Named { name: "b".into(), shape: vec![1], values: &values[..1] },
        ];
        write_tensors(&path, &tensors, r#"{"format":"x"}"#.into()).unwrap();
        let file = TensorFile::read(&path).unwrap();
        assert_eq!(file.metadata(), r#"{"format":"x"}"#);
        assert_eq!(file.tensor("a").unwrap(), (vec![2, 3], values.to_vec()));
        assert!(file.contains("b") && !file.contains("c"));
        assert!(file.tensor("c").unwrap_err().to_string().contains("c: no such tensor"));
        // A shape that does not hold the values is refused when writing.
        let wrong = [Named { name: "a".into(), shape: vec![4], values: &values }];
        assert!(matches!(write_tensors(&path, &wrong, String::new()), Err(Error::Format { .. })));
        std::fs::write(&path, b"not safetensors").unwrap();
        assert!(matches!(TensorFile::read(&path), Err(Error::Format { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
