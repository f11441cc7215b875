//! Saving and loading a layer as JSON (atomic write: temporary file in the same folder, then rename).

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::layer::{PlacesGraph, SpatialHash, SubmapRecord};
use crate::{Params, PlacesError, PlacesLayer};

/// File format version written by [`PlacesLayer::save`].
pub const FORMAT_VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
struct Saved {
    format_version: u32,
    params: Params,
    submaps: Vec<SubmapRecord>,
    graph: PlacesGraph,
}

impl PlacesLayer {
    /// Serializes the layer (settings, submaps with their tiles and transforms, graph) to JSON.
    ///
    /// # Errors
    /// [`PlacesError::Serde`].
    pub fn to_json(&self) -> Result<String, PlacesError> {
        let saved = SavedRef {
            format_version: FORMAT_VERSION,
            params: &self.params,
            submaps: &self.submaps,
            graph: &self.graph,
        };
        Ok(serde_json::to_string(&saved)?)
    }

    /// Reads a layer written by [`PlacesLayer::to_json`], checking its consistency.
    ///
    /// # Errors
    /// [`PlacesError::Serde`], [`PlacesError::Corrupt`], [`PlacesError::InvalidParams`].
    pub fn from_json(json: &str) -> Result<Self, PlacesError> {
        let saved: Saved = serde_json::from_str(json)?;
        if saved.format_version != FORMAT_VERSION {
            return Err(PlacesError::Corrupt(format!(
                "format version {} (expected {FORMAT_VERSION})",
                saved.format_version
            )));
        }
        saved.params.validate()?;
        let mut order = HashMap::new();
        let mut kept = 0usize;
        for (o, s) in saved.submaps.iter().enumerate() {
            if order.insert(s.id, o).is_some() {
                return Err(PlacesError::Corrupt(format!("submap {:?} twice", s.id)));
            }
            for (i, t) in s.tiles.iter().enumerate() {
                if let Some(n) = t.node {
                    kept += 1;
                    match saved.graph.node_weight(n) {
                        Some(p) if p.id.submap == s.id && p.id.tile as usize == i => {}
                        _ => {
                            return Err(PlacesError::Corrupt(format!(
                                "tile {i} of submap {:?} points at a wrong or missing node",
                                s.id
                            )));
                        }
                    }
                }
            }
        }
        if kept != saved.graph.node_count() {
            return Err(PlacesError::Corrupt(format!(
                "{} places in the graph, {kept} kept tiles",
                saved.graph.node_count()
            )));
        }
        let mut layer = PlacesLayer {
            params: saved.params,
            submaps: saved.submaps,
            order,
            graph: saved.graph,
            hash: SpatialHash::default(),
            kept: SpatialHash::default(),
        };
        layer.rebuild_hash();
        Ok(layer)
    }

    /// Writes the layer to `path` atomically (a temporary file beside it, flushed, then renamed).
    ///
    /// # Errors
    /// [`PlacesError::Io`], [`PlacesError::Serde`].
    pub fn save(&self, path: &Path) -> Result<(), PlacesError> {
        let json = self.to_json()?;
        let io = |source| PlacesError::Io {
            path: path.to_path_buf(),
            source,
        };
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => std::path::PathBuf::from("."),
        };
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
        let write = || -> std::io::Result<()> {
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(json.as_bytes())?;
            f.sync_all()?;
            std::fs::rename(&tmp, path)
        };
        write().map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            io(e)
        })
    }

    /// Reads a layer saved with [`PlacesLayer::save`].
    ///
    /// # Errors
    /// [`PlacesError::Io`] and those of [`PlacesLayer::from_json`].
    pub fn load(path: &Path) -> Result<Self, PlacesError> {
        let json = std::fs::read_to_string(path).map_err(|source| PlacesError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json(&json)
    }
}

#[derive(Serialize)]
struct SavedRef<'a> {
    format_version: u32,
    params: &'a Params,
    submaps: &'a [SubmapRecord],
    graph: &'a PlacesGraph,
}
