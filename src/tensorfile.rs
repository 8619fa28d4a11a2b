//! Raw tensors in safetensors files: reading named f32 tensors with their shapes checked, and writing
//! f32 tensors atomically ([`crate::io::write_atomic`]).

use std::path::Path;

use safetensors::{tensor::TensorView, Dtype};

use crate::error::ModelError;
use crate::model::weights::{SafetensorsFile, WeightSource};

/// An f32 tensor read from a file.
#[derive(Clone, Debug)]
pub struct HostTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// Opens a safetensors file of raw tensors.
pub fn open(path: &Path) -> Result<SafetensorsFile, ModelError> {
    SafetensorsFile::open(path)
}

/// Reads tensor `name` as f32; `shape` entries of `None` match any size. Errors name the file and tensor.
pub fn read_f32(
    src: &dyn WeightSource,
    name: &str,
    shape: &[Option<usize>],
) -> Result<HostTensor, ModelError> {
    let path = src.origin().to_path_buf();
    let (dtype, actual, bytes) = src.get(name).ok_or_else(|| ModelError::Missing {
        path: path.clone(),
        name: name.into(),
        expected: shape.iter().map(|s| s.unwrap_or(0)).collect(),
    })?;
    if dtype != Dtype::F32 {
        return Err(ModelError::Dtype {
            path,
            name: name.into(),
            actual: dtype.to_string(),
            expected: "F32".into(),
        });
    }
    let ok = actual.len() == shape.len()
        && actual
            .iter()
            .zip(shape)
            .all(|(a, s)| s.is_none_or(|s| s == *a));
    if !ok {
        return Err(ModelError::Shape {
            path,
            name: name.into(),
            actual,
            expected: shape.iter().map(|s| s.unwrap_or(0)).collect(),
        });
    }
    Ok(HostTensor {
        shape: actual,
        data: bytemuck::pod_collect_to_vec(bytes),
    })
}

/// Writes f32 tensors to `path` atomically.
pub fn write_f32(path: &Path, tensors: &[(String, Vec<usize>, &[f32])]) -> Result<(), ModelError> {
    let err = |m: String| ModelError::Read {
        path: path.into(),
        message: m,
    };
    let views = tensors
        .iter()
        .map(|(n, s, d)| {
            TensorView::new(Dtype::F32, s.clone(), bytemuck::cast_slice(d))
                .map(|v| (n.clone(), v))
                .map_err(|e| err(format!("tensor {n}: {e}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let bytes = safetensors::tensor::serialize(views, None).map_err(|e| err(e.to_string()))?;
    crate::io::write_atomic(path, &bytes).map_err(|e| err(format!("cannot write: {e}")))
}
