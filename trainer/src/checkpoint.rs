//! Checkpoints: the policy's parameters as safetensors, with the model configuration and
//! the variant in the file's metadata so that a checkpoint describes itself.

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::Path;

use safetensors::{Dtype, View};

use crate::model::{ModelConfig, Policy, Variant};
use crate::{Error, Result};

struct F32View {
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

impl View for F32View {
    fn dtype(&self) -> Dtype {
        Dtype::F32
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.bytes)
    }
    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}

/// Writes `bytes` to `path` atomically (`tracekit_schema::fsio`).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    Ok(tracekit_schema::fsio::write_bytes_atomic(path, bytes)?)
}

/// Save the policy's parameters.
pub fn save(policy: &Policy, variant: Variant, step: usize, path: &Path) -> Result<()> {
    let mut tensors = Vec::new();
    for (name, var) in policy.params().named() {
        let values = var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
        let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        tensors.push((
            name.clone(),
            F32View {
                shape: var.dims().to_vec(),
                bytes,
            },
        ));
    }
    let config = serde_json::to_string(policy.config()).map_err(|e| Error::Checkpoint {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let metadata = HashMap::from([
        ("format".to_string(), "tracekit-policy".to_string()),
        ("variant".to_string(), variant.name().to_string()),
        ("step".to_string(), step.to_string()),
        ("model_config".to_string(), config),
    ]);
    let bytes = safetensors::serialize(tensors, Some(metadata)).map_err(|e| Error::Checkpoint {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    write_atomic(path, &bytes)
}

/// Read a checkpoint back into a new policy; returns it with its variant.
pub fn load(path: &Path) -> Result<(Policy, Variant)> {
    let bad = |message: String| Error::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let (_, header) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let meta = header
        .metadata()
        .clone()
        .ok_or_else(|| bad("no metadata".into()))?;
    let config: ModelConfig = meta
        .get("model_config")
        .and_then(|c| serde_json::from_str(c).ok())
        .ok_or_else(|| bad("no readable model_config in the metadata".into()))?;
    let variant = meta
        .get("variant")
        .and_then(|v| Variant::parse(v))
        .ok_or_else(|| bad("no known variant in the metadata".into()))?;
    let device = candle_core::Device::Cpu;
    let policy = Policy::new(config, 0, &device)?;
    let tensors = candle_core::safetensors::load_buffer(&bytes, &device)?;
    for (name, var) in policy.params().named() {
        let t = tensors
            .get(name)
            .ok_or_else(|| bad(format!("parameter `{name}` is missing")))?;
        if t.dims() != var.dims() {
            return Err(bad(format!(
                "parameter `{name}` has shape {:?}, the model expects {:?}",
                t.dims(),
                var.dims()
            )));
        }
        var.set(t)?;
    }
    Ok((policy, variant))
}
