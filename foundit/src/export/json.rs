//! Our scene-graph JSON: [`SceneGraph`] as is, pretty-printed, with `schema` and `version` first.

use std::path::Path;

use super::{ExportError, Result, SCHEMA, SCHEMA_VERSION, SceneGraph, io_err, write_bytes};

/// Writes the scene graph as our versioned JSON (atomically).
///
/// # Errors
/// [`ExportError::Invalid`] for an inconsistent graph ([`SceneGraph::validate`]), I/O errors.
pub fn write_json(graph: &SceneGraph, path: &Path) -> Result<()> {
    graph.validate()?;
    let text = serde_json::to_vec_pretty(graph).map_err(|source| ExportError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    write_bytes(path, &text)
}

/// Parses our scene-graph JSON, checking the schema name and version before the body.
///
/// # Errors
/// [`ExportError::Schema`] for another kind of file, [`ExportError::Version`] for another schema
/// version, [`ExportError::Json`] for malformed content, [`ExportError::Invalid`] for dangling edges.
pub fn parse_json(text: &str, path: &Path) -> Result<SceneGraph> {
    #[derive(serde::Deserialize)]
    struct Header {
        schema: Option<String>,
        version: Option<u32>,
    }
    let json = |source| ExportError::Json {
        path: path.to_path_buf(),
        source,
    };
    let h: Header = serde_json::from_str(text).map_err(json)?;
    let found = h.schema.unwrap_or_default();
    if found != SCHEMA {
        return Err(ExportError::Schema {
            path: path.to_path_buf(),
            found,
        });
    }
    let version = h.version.unwrap_or(0);
    if version != SCHEMA_VERSION {
        return Err(ExportError::Version {
            path: path.to_path_buf(),
            found: version,
            supported: SCHEMA_VERSION,
        });
    }
    let g: SceneGraph = serde_json::from_str(text).map_err(json)?;
    g.validate()?;
    Ok(g)
}

/// Reads our scene-graph JSON ([`parse_json`]).
///
/// # Errors
/// As [`parse_json`], and I/O errors.
pub fn read_json(path: &Path) -> Result<SceneGraph> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    parse_json(&text, path)
}
