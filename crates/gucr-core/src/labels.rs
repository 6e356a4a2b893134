//! The label table: panoptic labels (classes and globally unique instances).
//!
//! Every pixel of a label image holds a `u16` label id. Ids index a
//! [`LabelTable`]; a label is either a *class* (road, sky, car, ...) or an
//! *instance* of a static object (a building) with its own globally unique id.
//! Only instance labels carry scene coordinates.
//!
//! # Ignore (void) labels
//! A label with [`Label::ignore`] set (`"ignore": true` in `labels.json`) is
//! *void*: "unlabelled", "don't care", the ego vehicle in a colour palette.
//! Its pixels are kept in the label images (the id is an ordinary dense id,
//! so every reader and check works unchanged) but they never vote for a
//! point's label, never get a training target, carry no loss and are not
//! scored. An ignore label is never an instance. Files without the field
//! read as `false`, so older tables mean what they meant.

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
    /// Whether this label is void (see the module docs): no vote, no
    /// target, no loss, not scored. Written only when true.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub ignore: bool,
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
        self.dense(|l| l.is_instance)
    }

    /// A dense lookup `id -> ignore`, sized to the largest id + 1.
    pub fn ignore_mask(&self) -> Vec<bool> {
        self.dense(|l| l.ignore)
    }

    /// A dense lookup `id -> flag(label)`, sized to the largest id + 1 (false for absent ids).
    fn dense(&self, flag: impl Fn(&Label) -> bool) -> Vec<bool> {
        let size = self
            .labels
            .iter()
            .map(|l| usize::from(l.id) + 1)
            .max()
            .unwrap_or(0);
        let mut mask = vec![false; size];
        for l in &self.labels {
            mask[usize::from(l.id)] = flag(l);
        }
        mask
    }

    /// Ids of the ignore (void) labels, ascending.
    pub fn ignore_ids(&self) -> Vec<LabelId> {
        let mut ids: Vec<_> = self
            .labels
            .iter()
            .filter(|l| l.ignore)
            .map(|l| l.id)
            .collect();
        ids.sort_unstable();
        ids
    }

    /// The first label whose name or class is `name` (ASCII case-insensitive).
    pub fn find(&self, name: &str) -> Option<&Label> {
        self.labels
            .iter()
            .find(|l| l.name.eq_ignore_ascii_case(name))
            .or_else(|| {
                self.labels
                    .iter()
                    .find(|l| l.class.eq_ignore_ascii_case(name))
            })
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
