//! Content checks shared by the builder and the reader: what a section
//! holds, beyond its structure.

use nalgebra::{Matrix3, Vector3};
use serde_json::Value;

use super::format::{NetworkInput, section};
use crate::labels::LabelTable;
use crate::map::cuboid::Cuboid;
use crate::model::NetworkContract;
use crate::pointcloud::PointCloud;
use crate::unwhiten::InstanceStats;

pub(super) fn check_labels(labels: &LabelTable) -> Result<(), String> {
    let mut ids: Vec<usize> = labels.labels.iter().map(|l| usize::from(l.id)).collect();
    ids.sort_unstable();
    for (i, &id) in ids.iter().enumerate() {
        if id != i {
            return Err(if i > 0 && ids[i - 1] == id {
                format!("label id {id} appears twice")
            } else {
                format!(
                    "label ids must be dense 0..{}, but id {i} is missing",
                    ids.len()
                )
            });
        }
    }
    Ok(())
}

/// Checks a network contract against the map it goes into.
pub(super) fn check_contract(
    contract: &NetworkContract,
    labels: &LabelTable,
    input: &NetworkInput,
) -> Result<(), String> {
    contract.validate().map_err(|e| e.to_string())?;
    if contract.num_labels as usize != labels.len() {
        return Err(format!(
            "the contract says the network predicts {} labels but the map's label table has {}: \
             the network was trained for another label table; retrain or re-export it for this map",
            contract.num_labels,
            labels.len()
        ));
    }
    let expected = NetworkInput::of_contract(contract);
    if *input != expected {
        return Err(format!(
            "the contract's input ({}x{}, RGB mean {:?}, std {:?}) differs from the map's input \
             section ({}x{}, mean {:?}, std {:?}); leave the input unset so that it follows the contract",
            expected.width,
            expected.height,
            expected.mean,
            expected.std,
            input.width,
            input.height,
            input.mean,
            input.std
        ));
    }
    Ok(())
}

pub(super) fn check_object(value: &Value) -> Result<(), String> {
    if value.is_object() {
        Ok(())
    } else {
        Err(format!("must be a JSON object, got {value}"))
    }
}

/// A content problem and the section it belongs to.
pub(super) type Blame = (&'static str, String);

pub(super) fn check_instances(
    labels: &LabelTable,
    instances: &[InstanceStats],
) -> Result<(), Blame> {
    let mask = labels.instance_mask();
    let mut seen = vec![false; mask.len()];
    for s in instances {
        let i = usize::from(s.label);
        if !mask.get(i).copied().unwrap_or(false) {
            return Err((
                section::INSTANCE_LABEL,
                format!("label {} is not an instance of the label table", s.label),
            ));
        }
        if std::mem::replace(&mut seen[i], true) {
            return Err((
                section::INSTANCE_LABEL,
                format!("label {} has two entries", s.label),
            ));
        }
        if !s.mean.iter().all(|v| v.is_finite()) {
            return Err((
                section::INSTANCE_MEAN,
                format!("mean of label {} is not finite", s.label),
            ));
        }
        if !(s.unwhitening.iter().all(|v| v.is_finite())
            && s.whitening.iter().all(|v| v.is_finite()))
        {
            return Err((
                section::INSTANCE_WHITENING,
                format!("whitening of label {} is not finite", s.label),
            ));
        }
        let residual = (s.whitening * s.unwhitening - Matrix3::identity()).amax();
        if residual > 1e-6 {
            return Err((
                section::INSTANCE_WHITENING,
                format!(
                    "whitening of label {} is not the inverse of its unwhitening (|W⁻¹W - I| = {residual:e})",
                    s.label
                ),
            ));
        }
    }
    Ok(())
}

pub(super) fn check_points(cloud: &PointCloud) -> Result<(), String> {
    if cloud.colours.len() != cloud.len() || cloud.labels.len() != cloud.len() {
        return Err(format!(
            "{} positions, {} colours and {} labels: one of each per point",
            cloud.len(),
            cloud.colours.len(),
            cloud.labels.len()
        ));
    }
    check_positions(&cloud.positions)
}

pub(super) fn check_positions(positions: &[Vector3<f32>]) -> Result<(), String> {
    match positions
        .iter()
        .position(|p| !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()))
    {
        Some(i) => Err(format!("position {i} is not finite")),
        None => Ok(()),
    }
}

pub(super) fn check_cuboids(labels: &LabelTable, cuboids: &[Cuboid]) -> Result<(), Blame> {
    let mask = labels.instance_mask();
    let mut seen = vec![false; mask.len()];
    for c in cuboids {
        c.validate()
            .map_err(|e| (section::CUBOID_HALF_EXTENTS, e.to_string()))?;
        let i = usize::from(c.label);
        if !mask.get(i).copied().unwrap_or(false) {
            return Err((
                section::CUBOID_LABEL,
                format!("label {} is not an instance of the label table", c.label),
            ));
        }
        if std::mem::replace(&mut seen[i], true) {
            return Err((
                section::CUBOID_LABEL,
                format!("label {} has two cuboids", c.label),
            ));
        }
    }
    Ok(())
}
