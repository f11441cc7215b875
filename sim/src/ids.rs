//! Identifier newtypes. All ids are 1-based; `0` in a per-pixel buffer means "none".

use serde::{Deserialize, Serialize};

/// A room (indoor room or outdoor area). `RoomId(k)` is `world.rooms()[k - 1]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct RoomId(pub u16);

/// A labelled object instance. `InstanceId(k)` is `world.objects()[k - 1]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct InstanceId(pub u32);

/// An object class. `ClassId(k)` is `world.classes()[k - 1]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct ClassId(pub u16);

impl RoomId {
    /// Index into `world.rooms()`.
    pub fn index(self) -> usize {
        (self.0 as usize).wrapping_sub(1)
    }
}
impl InstanceId {
    /// Index into `world.objects()`.
    pub fn index(self) -> usize {
        (self.0 as usize).wrapping_sub(1)
    }
}
impl ClassId {
    /// Index into `world.classes()`.
    pub fn index(self) -> usize {
        (self.0 as usize).wrapping_sub(1)
    }
}
