//! `gucr map add-network`: put a trained network and its contract into an
//! existing map.

use std::path::Path;

use anyhow::{Context, Result, bail};
use gucr_core::map::{GMap, provenance_now};
use gucr_core::model::{Network, NetworkContract, NetworkOptions};

use super::Outcome;

/// Reads a contract file (JSON, as the trainer writes it).
pub(crate) fn read_contract(path: &Path) -> Result<NetworkContract> {
    let text = std::fs::read(path)
        .with_context(|| format!("cannot read the network contract {}", path.display()))?;
    let contract: NetworkContract = serde_json::from_slice(&text).with_context(|| {
        format!(
            "{} is not a network contract (the JSON object of docs/network.md, as the trainer \
             exports it next to the ONNX file)",
            path.display()
        )
    })?;
    contract
        .validate()
        .with_context(|| format!("in the network contract {}", path.display()))?;
    Ok(contract)
}

/// `gucr map add-network MAP --onnx M --contract C --out NEW [--overwrite]`.
pub(crate) fn add_network(
    map_path: &Path,
    onnx_path: &Path,
    contract_path: &Path,
    out: &Path,
    overwrite: bool,
) -> Result<Outcome> {
    super::refuse_to_overwrite(out, overwrite)?;
    let map = GMap::open(map_path)?;
    let contract = read_contract(contract_path)?;
    if contract.num_labels as usize != map.labels().len() {
        bail!(
            "the network contract {} says the network predicts {} labels but the map {} has {} \
             labels: the network was trained for another label table; train it on this map's \
             dataset (or pass the map it was trained for)",
            contract_path.display(),
            contract.num_labels,
            map_path.display(),
            map.labels().len()
        );
    }
    let onnx = std::fs::read(onnx_path)
        .with_context(|| format!("cannot read the ONNX model {}", onnx_path.display()))?;
    // Loading it is the check: ONNX Runtime accepts the bytes, and the
    // declared tensors match the contract.
    Network::from_bytes(
        &onnx,
        &onnx_path.display().to_string(),
        contract.clone(),
        &NetworkOptions::default(),
    )
    .with_context(|| {
        format!(
            "checking {} against {}",
            onnx_path.display(),
            contract_path.display()
        )
    })?;

    let note = serde_json::json!({
        "onnx": onnx_path.display().to_string(),
        "contract": contract_path.display().to_string(),
        "onnx_bytes": onnx.len(),
        "added": provenance_now(),
    });
    let new = map
        .with_network(&onnx, contract, note)
        .with_context(|| format!("adding the network to {}", map_path.display()))?;
    new.write(out)?;
    println!(
        "wrote {}: {} with the network {} ({} bytes, input {}x{}, {} labels, stride {}){}",
        out.display(),
        map_path.display(),
        onnx_path.display(),
        onnx.len(),
        new.input().width,
        new.input().height,
        map.labels().len(),
        new.network_contract().map_or(0, |c| c.output_stride),
        if map.network_onnx().is_some() {
            "; it replaces the map's previous network"
        } else {
            ""
        }
    );
    Ok(Outcome::Success)
}
