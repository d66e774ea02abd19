//! Checkpoints: the policy's parameters as safetensors, with the model configuration and
//! the variant in the file's metadata so that a checkpoint describes itself.

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::Path;

use safetensors::{Dtype, View};

use crate::error::CheckpointProblem;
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
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    Ok(tracekit_schema::fsio::write_bytes_atomic(path, bytes)?)
}

/// Save the policy's parameters.
pub(crate) fn save(policy: &Policy, variant: Variant, step: usize, path: &Path) -> Result<()> {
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
    let bad = |problem| Error::Checkpoint {
        path: path.to_path_buf(),
        problem: Box::new(problem),
    };
    let config =
        serde_json::to_string(policy.config()).map_err(|e| bad(CheckpointProblem::Config(e)))?;
    let metadata = HashMap::from([
        ("format".to_string(), "tracekit-policy".to_string()),
        ("variant".to_string(), variant.name().to_string()),
        ("step".to_string(), step.to_string()),
        ("model_config".to_string(), config),
    ]);
    let bytes = safetensors::serialize(tensors, Some(metadata))
        .map_err(|e| bad(CheckpointProblem::Safetensors(e)))?;
    write_atomic(path, &bytes)
}

/// Reads a checkpoint `tracekit train` wrote (`model.safetensors`) back into a new policy;
/// returns it with the variant it was trained as.
pub fn load(path: &Path) -> Result<(Policy, Variant)> {
    let bad = |problem| Error::Checkpoint {
        path: path.to_path_buf(),
        problem: Box::new(problem),
    };
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| bad(CheckpointProblem::Safetensors(e)))?;
    let meta = header
        .metadata()
        .clone()
        .ok_or_else(|| bad(CheckpointProblem::NoMetadata))?;
    let config: ModelConfig = serde_json::from_str(
        meta.get("model_config")
            .ok_or_else(|| bad(CheckpointProblem::NoConfig))?,
    )
    .map_err(|e| bad(CheckpointProblem::Config(e)))?;
    let variant = meta
        .get("variant")
        .and_then(|v| Variant::parse(v))
        .ok_or_else(|| bad(CheckpointProblem::NoVariant))?;
    let device = candle_core::Device::Cpu;
    let policy = Policy::new(config, 0, &device)?;
    let tensors = candle_core::safetensors::load_buffer(&bytes, &device)?;
    for (name, var) in policy.params().named() {
        let t = tensors
            .get(name)
            .ok_or_else(|| bad(CheckpointProblem::MissingParameter(name.clone())))?;
        if t.dims() != var.dims() {
            return Err(bad(CheckpointProblem::ParameterShape {
                name: name.clone(),
                found: t.dims().to_vec(),
                expected: var.dims().to_vec(),
            }));
        }
        var.set(t)?;
    }
    Ok((policy, variant))
}
