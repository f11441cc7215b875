//! Typed keys and the heterogeneous value store.

use crate::error::{Error, Result};
use crate::lie::Variable;
use std::any::Any;
use std::collections::BTreeMap;
use std::marker::PhantomData;

/// A key that remembers the type of the variable it names. Ids are shared by all types: one id
/// names one variable.
pub struct Key<G> {
    /// The numeric id (as in graph files).
    pub id: u64,
    _g: PhantomData<fn() -> G>,
}

impl<G> Key<G> {
    /// A key with this id.
    pub const fn new(id: u64) -> Self {
        Self {
            id,
            _g: PhantomData,
        }
    }
}
impl<G> Clone for Key<G> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<G> Copy for Key<G> {}
impl<G> std::fmt::Debug for Key<G> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Key({})", self.id)
    }
}
impl<G> PartialEq for Key<G> {
    fn eq(&self, other: &Self) -> bool {
        self.id == other.id
    }
}
impl<G> Eq for Key<G> {}

/// Object-safe view of a [`Variable`] for the value store.
pub trait DynVariable: Send + Sync + std::fmt::Debug {
    /// Tangent dimension.
    fn dim(&self) -> usize;
    /// The retracted value `self ⊕ delta` (the variable's [`Variable::retract`]).
    fn retract_boxed(&self, delta: &[f64]) -> Box<dyn DynVariable>;
    /// Boxed clone.
    fn clone_boxed(&self) -> Box<dyn DynVariable>;
    /// For downcasting.
    fn as_any(&self) -> &dyn Any;
}

impl<G: Variable> DynVariable for G {
    fn dim(&self) -> usize {
        G::DIM
    }
    fn retract_boxed(&self, delta: &[f64]) -> Box<dyn DynVariable> {
        Box::new(self.retract(delta))
    }
    fn clone_boxed(&self) -> Box<dyn DynVariable> {
        Box::new(self.clone())
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
}

/// Values of the variables, by id.
#[derive(Debug, Default)]
pub struct Values {
    map: BTreeMap<u64, Box<dyn DynVariable>>,
}

impl Clone for Values {
    fn clone(&self) -> Self {
        Self {
            map: self
                .map
                .iter()
                .map(|(k, v)| (*k, v.clone_boxed()))
                .collect(),
        }
    }
}

impl Values {
    /// Empty store.
    pub fn new() -> Self {
        Self::default()
    }
    /// Inserts (or replaces) a value.
    pub fn insert<G: Variable>(&mut self, key: Key<G>, value: G) {
        self.map.insert(key.id, Box::new(value));
    }
    /// Inserts a boxed value.
    pub fn insert_boxed(&mut self, id: u64, value: Box<dyn DynVariable>) {
        self.map.insert(id, value);
    }
    /// The value under `key`.
    ///
    /// # Errors
    /// [`Error::MissingKey`] or [`Error::WrongType`].
    pub fn get<G: Variable>(&self, key: Key<G>) -> Result<&G> {
        self.get_id(key.id)
    }
    /// The value under a raw id, as type `G`.
    ///
    /// # Errors
    /// [`Error::MissingKey`] or [`Error::WrongType`].
    pub fn get_id<G: Variable>(&self, id: u64) -> Result<&G> {
        let v = self.map.get(&id).ok_or(Error::MissingKey(id))?;
        v.as_any().downcast_ref::<G>().ok_or(Error::WrongType(id))
    }
    /// The untyped value under an id.
    pub fn get_dyn(&self, id: u64) -> Option<&dyn DynVariable> {
        self.map.get(&id).map(|b| b.as_ref())
    }
    /// Whether `id` is present.
    pub fn contains(&self, id: u64) -> bool {
        self.map.contains_key(&id)
    }
    /// Number of variables.
    pub fn len(&self) -> usize {
        self.map.len()
    }
    /// Whether empty.
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }
    /// Ids in increasing order.
    pub fn ids(&self) -> impl Iterator<Item = u64> + '_ {
        self.map.keys().copied()
    }
    /// Replaces the value under `id` by its retraction by `delta` (no-op for a missing id).
    pub fn retract_id(&mut self, id: u64, delta: &[f64]) {
        if let Some(v) = self.map.get_mut(&id) {
            *v = v.retract_boxed(delta);
        }
    }
    /// All values of type `G`, by id.
    pub fn collect<G: Variable>(&self) -> BTreeMap<u64, G> {
        self.map
            .iter()
            .filter_map(|(k, v)| v.as_any().downcast_ref::<G>().map(|g| (*k, g.clone())))
            .collect()
    }
}
