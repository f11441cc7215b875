//! Model manifests: a small TOML or JSON file next to each `.onnx` that says what the model is and what
//! it promises (inputs, outputs, per-layer token taps), validated against the session on load.
//!
//! ```toml
//! family = "vggt"
//! patch_size = 14
//! layer_count = 24
//! special_tokens = 5
//! token_dim = 2048
//! layer_outputs = "tokens_{layer}"     # name pattern of the per-layer token outputs
//!
//! [[inputs]]
//! name = "images"
//! shape = ["S", 3, "H", "W"]           # integers are fixed, strings are symbolic
//! mean = [0.0, 0.0, 0.0]               # per-channel normalization x' = (x - mean) / std
//! std = [1.0, 1.0, 1.0]
//!
//! [[outputs]]
//! name = "depth"
//! shape = ["S", "H", "W", 1]
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{GfmError, Result};

/// What kind of model a manifest describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelFamily {
    /// VGGT (Wang et al. 2025): depth, confidence, 9-D pose encoding, per-layer aggregator tokens.
    Vggt,
    /// Depth Anything 3: same outputs as VGGT in this crate's adapter.
    Da3,
    /// CLIP-like image tower.
    ClipImage,
    /// CLIP-like text tower.
    ClipText,
    /// Text-prompted instance segmenter (SAM3-style).
    Sam,
    /// A plain ViT whose per-layer tokens are probed.
    VitProbe,
    /// Anything else (the manifest is still validated).
    Other,
}

/// One dimension of a promised shape: a fixed size or a symbol (`"S"`, `"H"`, `"batch"`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Dim {
    /// A fixed size.
    Fixed(i64),
    /// A symbolic size: any value, the same wherever the symbol repeats.
    Symbol(String),
}

impl std::fmt::Display for Dim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Dim::Fixed(n) => write!(f, "{n}"),
            Dim::Symbol(s) => write!(f, "{s}"),
        }
    }
}

/// Element type of a tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DType {
    /// 32-bit float.
    #[default]
    F32,
    /// 64-bit integer (token ids).
    I64,
    /// 32-bit integer.
    I32,
}

/// A promised input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputSpec {
    /// Input name in the graph.
    pub name: String,
    /// Promised shape.
    pub shape: Vec<Dim>,
    /// Element type.
    #[serde(default)]
    pub dtype: DType,
    /// Per-channel mean subtracted by the preprocessing (images), in [0, 1] units.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean: Option<Vec<f32>>,
    /// Per-channel standard deviation divided by the preprocessing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub std: Option<Vec<f32>>,
}

/// A promised output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutputSpec {
    /// Output name in the graph.
    pub name: String,
    /// Promised shape.
    pub shape: Vec<Dim>,
    /// Role of the output for an adapter (`depth`, `depth_conf`, `pose_enc`, `world_points`, `masks`,
    /// `boxes`, `scores`, `embedding`); when absent the adapter looks the output up by its usual name.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub role: Option<String>,
    /// An optional output may be missing from the model.
    #[serde(default)]
    pub optional: bool,
}

/// The manifest of one ONNX model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelManifest {
    /// Model family (selects the adapter).
    pub family: ModelFamily,
    /// Free-form name.
    #[serde(default)]
    pub name: String,
    /// Promised inputs.
    pub inputs: Vec<InputSpec>,
    /// Promised outputs (besides the per-layer token outputs).
    #[serde(default)]
    pub outputs: Vec<OutputSpec>,
    /// ViT patch size in pixels (14 for VGGT / DA3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patch_size: Option<usize>,
    /// Number of transformer layers whose tokens the model exposes (VGGT 24, DA3-LARGE 24, DA3-GIANT 40).
    #[serde(default)]
    pub layer_count: usize,
    /// Name pattern of the per-layer token outputs; `{layer}` is replaced by the 0-based layer index.
    /// Each such output has shape `[S, special_tokens + P, token_dim]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layer_outputs: Option<String>,
    /// Special tokens in front of the patch tokens (VGGT: 1 camera + 4 register = 5).
    #[serde(default)]
    pub special_tokens: usize,
    /// Channel width of the tokens (VGGT 2048 = frame and global attention concatenated).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub token_dim: Option<usize>,
}

impl ModelManifest {
    /// Parses a manifest from TOML text.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self> {
        toml::from_str(text).map_err(|e| GfmError::Manifest {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }

    /// Parses a manifest from JSON text.
    pub fn from_json_str(text: &str, path: &Path) -> Result<Self> {
        serde_json::from_str(text).map_err(|e| GfmError::Manifest {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }

    /// Reads a manifest file (`.toml` or `.json`).
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| GfmError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        match path.extension().and_then(|e| e.to_str()) {
            Some("json") => Self::from_json_str(&text, path),
            _ => Self::from_toml_str(&text, path),
        }
    }

    /// The manifest beside an ONNX file: `model.toml`, else `model.json`, else `model.onnx.toml`.
    pub fn beside(onnx: &Path) -> Result<(Self, PathBuf)> {
        let candidates = [
            onnx.with_extension("toml"),
            onnx.with_extension("json"),
            PathBuf::from(format!("{}.toml", onnx.display())),
        ];
        for c in &candidates {
            if c.is_file() {
                return Ok((Self::from_file(c)?, c.clone()));
            }
        }
        Err(GfmError::Manifest {
            path: candidates[0].clone(),
            message: format!("no manifest (.toml or .json) next to {}", onnx.display()),
        })
    }

    /// Name of the token output of `layer` (0-based), if the model has per-layer tokens.
    pub fn layer_output_name(&self, layer: usize) -> Option<String> {
        self.layer_outputs
            .as_ref()
            .map(|p| p.replace("{layer}", &layer.to_string()))
    }

    /// The output spec with the given role, or else with the given usual name.
    pub fn output_for(&self, role: &str, usual_name: &str) -> Option<&OutputSpec> {
        self.outputs
            .iter()
            .find(|o| o.role.as_deref() == Some(role))
            .or_else(|| {
                self.outputs
                    .iter()
                    .find(|o| o.role.is_none() && o.name == usual_name)
            })
    }

    /// The first input whose dtype is `f32` and rank 4 (the image input of vision models).
    pub fn image_input(&self) -> Option<&InputSpec> {
        self.inputs
            .iter()
            .find(|i| i.dtype == DType::F32 && i.shape.len() == 4)
    }
}

/// Checks a promised shape against the session's shape (`-1` = dynamic there). Symbols bind to the
/// fixed sizes the session reports and must bind consistently within one tensor.
pub(crate) fn shape_compatible(promised: &[Dim], actual: &[i64]) -> bool {
    if promised.len() != actual.len() {
        return false;
    }
    let mut bound: Vec<(&str, i64)> = Vec::new();
    for (p, &a) in promised.iter().zip(actual) {
        match p {
            Dim::Fixed(n) => {
                if a >= 0 && a != *n {
                    return false;
                }
            }
            Dim::Symbol(s) => {
                if a >= 0 {
                    if let Some((_, v)) = bound.iter().find(|(k, _)| k == s) {
                        if *v != a {
                            return false;
                        }
                    } else {
                        bound.push((s.as_str(), a));
                    }
                }
            }
        }
    }
    true
}

/// Formats a promised shape like `[S, 3, H, W]`.
pub(crate) fn format_shape(shape: &[Dim]) -> String {
    let parts: Vec<String> = shape.iter().map(ToString::to_string).collect();
    format!("[{}]", parts.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes() {
        let p = vec![
            Dim::Symbol("S".into()),
            Dim::Fixed(3),
            Dim::Symbol("H".into()),
            Dim::Symbol("H".into()),
        ];
        assert!(shape_compatible(&p, &[-1, 3, -1, -1]));
        assert!(shape_compatible(&p, &[2, 3, 28, 28]));
        assert!(!shape_compatible(&p, &[2, 3, 28, 14]));
        assert!(!shape_compatible(&p, &[2, 4, 28, 28]));
        assert!(!shape_compatible(&p, &[2, 3, 28]));
    }

    #[test]
    fn parse_toml() {
        let text = r#"
family = "vggt"
patch_size = 14
layer_count = 2
layer_outputs = "tokens_{layer}"
special_tokens = 5
[[inputs]]
name = "images"
shape = ["S", 3, "H", "W"]
[[outputs]]
name = "depth"
shape = ["S", "H", "W", 1]
"#;
        let m = ModelManifest::from_toml_str(text, Path::new("x.toml")).unwrap();
        assert_eq!(m.family, ModelFamily::Vggt);
        assert_eq!(m.layer_output_name(1).as_deref(), Some("tokens_1"));
        assert_eq!(m.inputs[0].shape[1], Dim::Fixed(3));
        assert!(m.output_for("depth", "depth").is_some());
    }
}
