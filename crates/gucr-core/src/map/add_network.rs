//! Putting a trained network and its contract, or new RANSAC defaults, into
//! an existing map, keeping everything else (statistics, cuboids, points,
//! unknown sections).
//!
//! `gucr map add-network` and the Python bindings' `Map.add_network` share
//! this; the caller loads the network once with ONNX Runtime first, which
//! checks the bytes and that the declared tensors match the contract.

use serde_json::Value;

use super::error::MapError;
use super::gmap::{GMap, section};
use crate::label_align::LabelAlignOptions;
use crate::model::NetworkContract;
use crate::pose::RansacOptions;

/// The key of the `ransac` section that holds the default pose refinement
/// (older readers ignore it: [`RansacOptions`] skips unknown fields).
pub const LABEL_ALIGN_KEY: &str = "label_align";

impl GMap {
    /// A copy of this map with `onnx` and `contract` as its network (a
    /// network it had is replaced) and `provenance["network"] = network_note`.
    ///
    /// Fails with [`MapError::InvalidContent`] when the contract's label count
    /// is not the map's (the network was trained for another label table) or
    /// the contract is invalid, and with the builder's errors otherwise.
    pub fn with_network(
        &self,
        onnx: &[u8],
        contract: NetworkContract,
        network_note: Value,
    ) -> Result<GMap, MapError> {
        contract
            .validate()
            .map_err(|e| MapError::content("network contract", e.to_string()))?;
        if contract.num_labels as usize != self.labels().len() {
            return Err(MapError::content(
                "network contract",
                format!(
                    "the network predicts {} labels but the map {} has {} labels: it was \
                     trained for another label table; train it on this map's dataset (or pass \
                     the map it was trained for)",
                    contract.num_labels,
                    self.source().display(),
                    self.labels().len()
                ),
            ));
        }
        let mut provenance = self.provenance().clone();
        if !provenance.is_object() {
            provenance = Value::Object(serde_json::Map::new());
        }
        provenance["network"] = network_note;
        self.rebuilt(self.ransac().clone(), provenance, Some((onnx, contract)))
    }

    /// A copy of this map whose RANSAC defaults (the `ransac` section, which
    /// `gucr localise` and `gucr.Localiser` start from) are `options`, with
    /// `provenance["ransac"] = note`; everything else travels unchanged.
    ///
    /// Fails with [`MapError::InvalidContent`] when the options are out of
    /// range.
    pub fn with_ransac(&self, options: &RansacOptions, note: Value) -> Result<GMap, MapError> {
        options
            .validate()
            .map_err(|e| MapError::content("ransac", e.to_string()))?;
        let mut value = serde_json::to_value(options)
            .map_err(|e| MapError::content("ransac", e.to_string()))?;
        // The pose refinement setting shares the section: keep it.
        if let Some(align) = self.ransac().get(LABEL_ALIGN_KEY) {
            value[LABEL_ALIGN_KEY] = align.clone();
        }
        let mut provenance = self.provenance().clone();
        if !provenance.is_object() {
            provenance = Value::Object(serde_json::Map::new());
        }
        provenance["ransac"] = note;
        let network = self.network_onnx().zip(self.network_contract().cloned());
        self.rebuilt(value, provenance, network)
    }

    /// A copy of this map whose default pose refinement after RANSAC is
    /// `options` (`None`: RANSAC's pose as it is), stored as
    /// `ransac.label_align`, with `provenance["label_align"] = note`.
    ///
    /// Fails with [`MapError::InvalidContent`] when the options are out of
    /// range or the map holds no cuboids to align with.
    pub fn with_label_align(
        &self,
        options: Option<&LabelAlignOptions>,
        note: Value,
    ) -> Result<GMap, MapError> {
        let mut value = self.ransac().clone();
        if !value.is_object() {
            value = Value::Object(serde_json::Map::new());
        }
        match options {
            Some(o) => {
                o.validate()
                    .map_err(|e| MapError::content(LABEL_ALIGN_KEY, e.to_string()))?;
                if self.cuboids().is_none_or(<[_]>::is_empty) {
                    return Err(MapError::content(
                        LABEL_ALIGN_KEY,
                        format!(
                            "{} holds no cuboids to align the labels with: rebuild it with `gucr map build` \
                             (which fits them)",
                            self.source().display()
                        ),
                    ));
                }
                value[LABEL_ALIGN_KEY] = serde_json::to_value(o)
                    .map_err(|e| MapError::content(LABEL_ALIGN_KEY, e.to_string()))?;
            }
            None => {
                if let Some(m) = value.as_object_mut() {
                    m.remove(LABEL_ALIGN_KEY);
                }
            }
        }
        let mut provenance = self.provenance().clone();
        if !provenance.is_object() {
            provenance = Value::Object(serde_json::Map::new());
        }
        provenance[LABEL_ALIGN_KEY] = note;
        let network = self.network_onnx().zip(self.network_contract().cloned());
        self.rebuilt(value, provenance, network)
    }

    /// The map's default pose refinement after RANSAC: `ransac.label_align`
    /// over [`LabelAlignOptions::default`], `None` when the key is absent or
    /// null (every map written before it existed).
    ///
    /// Fails with [`MapError::InvalidContent`] naming the map when the
    /// value has unknown fields, wrong types or out-of-range values.
    pub fn label_align_options(&self) -> Result<Option<LabelAlignOptions>, MapError> {
        let Some(value) = self.ransac().get(LABEL_ALIGN_KEY).filter(|v| !v.is_null()) else {
            return Ok(None);
        };
        let fix = |reason: String| {
            MapError::content(
                LABEL_ALIGN_KEY,
                format!(
                    "{reason} in {}: rewrite it with `gucr map ransac {} --refine labels|none \
                     --out NEW`",
                    self.source().display(),
                    self.source().display()
                ),
            )
        };
        let options: LabelAlignOptions =
            serde_json::from_value(value.clone()).map_err(|e| fix(e.to_string()))?;
        options.validate().map_err(|e| fix(e.to_string()))?;
        Ok(Some(options))
    }

    /// The map's RANSAC defaults as options: the `ransac` section over
    /// [`RansacOptions::default`] (fields it lacks keep their defaults).
    ///
    /// Fails with [`MapError::InvalidContent`] naming the map when the section
    /// has fields of the wrong type or out-of-range values.
    pub fn ransac_options(&self) -> Result<RansacOptions, MapError> {
        let fix = |reason: String| {
            MapError::content(
                "ransac",
                format!(
                    "{reason} in {}: rewrite it with `gucr map ransac {} --out NEW` and valid \
                     values",
                    self.source().display(),
                    self.source().display()
                ),
            )
        };
        let options: RansacOptions =
            serde_json::from_value(self.ransac().clone()).map_err(|e| fix(e.to_string()))?;
        options.validate().map_err(|e| fix(e.to_string()))?;
        Ok(options)
    }

    /// This map's content with another `ransac` section, provenance and
    /// network (unknown sections included).
    fn rebuilt(
        &self,
        ransac: Value,
        provenance: Value,
        network: Option<(&[u8], NetworkContract)>,
    ) -> Result<GMap, MapError> {
        let cloud = self.point_cloud();
        // Sections this version does not interpret travel along unchanged.
        let extras: Vec<_> = self
            .sections()
            .iter()
            .filter(|s| !section::ALL.contains(&s.name.as_str()))
            .filter_map(|s| self.section(&s.name))
            .collect();
        let mut builder = GMap::builder(self.labels(), *self.camera(), self.instances())
            .ransac(ransac)
            .provenance(provenance);
        if let Some((onnx, contract)) = network {
            builder = builder.network(onnx, contract);
        }
        if let Some(cuboids) = self.cuboids() {
            builder = builder.cuboids(cuboids);
        }
        if let Some(cloud) = &cloud {
            builder = builder.point_cloud(cloud);
        }
        for (info, bytes) in extras {
            builder =
                builder.extra_section(info.name.clone(), info.dtype, info.shape.clone(), bytes);
        }
        builder.build()
    }
}
