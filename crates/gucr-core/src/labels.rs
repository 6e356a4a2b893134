//! The label table: panoptic labels (classes and globally unique instances).
//!
//! Every pixel of a label image holds a `u16` label id. Ids index a
//! [`LabelTable`]; a label is either a *class* (road, sky, car, ...) or an
//! *instance* of a static object (a building) with its own globally unique id.
//! Only instance labels carry scene coordinates.

use serde::{Deserialize, Serialize};

/// A label id as stored in 16-bit label images.
pub type LabelId = u16;

/// One entry of the label table.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Label {
    /// The id stored in label images.
    pub id: LabelId,
    /// A human-readable name, e.g. `sky` or `building_0042`.
    pub name: String,
    /// The semantic class, e.g. `building` for every building instance.
    pub class: String,
    /// Whether this label is a unique instance with scene coordinates.
    pub is_instance: bool,
}

/// All labels of a dataset or map, indexed by id.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LabelTable {
    /// The labels; `labels[i].id` need not equal `i`.
    pub labels: Vec<Label>,
}

impl LabelTable {
    /// The label with this id.
    pub fn get(&self, id: LabelId) -> Option<&Label> {
        self.labels.iter().find(|l| l.id == id)
    }

    /// Number of labels.
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// Whether the table is empty.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    /// A dense lookup `id -> is_instance`, sized to the largest id + 1.
    pub fn instance_mask(&self) -> Vec<bool> {
        let size = self
            .labels
            .iter()
            .map(|l| usize::from(l.id) + 1)
            .max()
            .unwrap_or(0);
        let mut mask = vec![false; size];
        for l in &self.labels {
            mask[usize::from(l.id)] = l.is_instance;
        }
        mask
    }

    /// Ids of all instance labels, ascending.
    pub fn instance_ids(&self) -> Vec<LabelId> {
        let mut ids: Vec<_> = self
            .labels
            .iter()
            .filter(|l| l.is_instance)
            .map(|l| l.id)
            .collect();
        ids.sort_unstable();
        ids
    }
}
