//! [`MapLocaliser`]: a map opened with its network, ready to localise query
//! images. Every front end (the CLI's batch and single-image paths,
//! `gucr.Localiser`) opens a map this way: the no-network error that says
//! how to get one, the `min_probability` check against the network's output
//! layout, the network sessions built from the map's ONNX bytes and
//! contract, the map's RANSAC options and its pose refinement after RANSAC
//! (`ransac.label_align`, or the caller's [`Refine`] choice).

use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard, PoisonError};

use thiserror::Error;

use super::pipeline::{ImageInput, ImageLocalisation, ImageLocaliseOptions, localise_image};
use super::{ModelError, Network, NetworkContract, NetworkOptions, OutputLayout};
use crate::Camera;
use crate::error::GeometryError;
use crate::label_align::{LabelAlignOptions, LabelAlignReport, Refine, refine_localised};
use crate::localise::LocaliseOptions;
use crate::map::{Cuboid, GMap, MapError};
use crate::pose::RansacOptions;
use crate::unwhiten::InstanceTable;

/// How to open a map's network.
#[derive(Debug, Clone, PartialEq)]
pub struct MapLocaliserOptions {
    /// Keep only pixels whose label probability is at least this (`None`:
    /// all). Refused for a network without a label head.
    pub min_probability: Option<f32>,
    /// ONNX Runtime threads inside one operator, per session (0: its
    /// default, one per physical core).
    pub intra_threads: usize,
    /// Network sessions to load (at least one): a batch runs one query per
    /// session at a time.
    pub sessions: usize,
    /// ONNX Runtime's threads spin between operators ([`NetworkOptions::spin`]).
    pub spin: bool,
    /// The pose refinement after RANSAC (`None`: the map's default,
    /// `ransac.label_align`).
    pub refine: Option<Refine>,
}

impl Default for MapLocaliserOptions {
    fn default() -> Self {
        Self {
            min_probability: None,
            intra_threads: 0,
            sessions: 1,
            spin: false,
            refine: None,
        }
    }
}

/// Why a map could not be opened for localisation.
#[derive(Debug, Error)]
pub enum MapLocaliserError {
    /// The map holds no network (`gucr map build` makes such maps): add a
    /// trained one, or check the map with the oracle.
    #[error(
        "{} holds no network, so it cannot localise images; add the trained one with \
         `gucr map add-network {} --onnx model.onnx --contract contract.json --out WITH_NETWORK.gmap` \
         (`make map` builds the demo city's map with its network) and localise against that map, \
         or check the map without a network with `gucr localise --oracle`",
        .map.display(),
        .map.display()
    )]
    NoNetwork {
        /// The map file.
        map: PathBuf,
    },
    /// `min_probability` was given for a network whose output layout has no
    /// label probabilities: leave it out.
    #[error(
        "the network of {} has output layout {layout} ({description}), which has no label \
         probabilities to filter; leave min_probability out for this map",
        .map.display()
    )]
    NoLabelProbabilities {
        /// The map file.
        map: PathBuf,
        /// The threshold given.
        min_probability: f32,
        /// The network's layout.
        layout: OutputLayout,
        /// The layout in words.
        description: String,
    },
    /// The label refinement was asked for (or is the map's default) and the
    /// map holds no cuboids to align the labels with.
    #[error(
        "the label refinement aligns the predicted labels with the map's cuboids, and {} holds \
         none: rebuild it with `gucr map build`, or switch the refinement off (`--refine none`; \
         refine=\"none\" from Python)",
        .map.display()
    )]
    NoCuboids {
        /// The map file.
        map: PathBuf,
    },
    /// The map's RANSAC section is invalid (the inner error says how to
    /// rewrite it).
    #[error(transparent)]
    Map(#[from] MapError),
    /// ONNX Runtime could not load the map's network.
    #[error("loading the network of {}: {source}", .map.display())]
    Network {
        /// The map file.
        map: PathBuf,
        /// What went wrong.
        source: ModelError,
    },
}

/// A map with its network sessions, instance table, camera and RANSAC
/// options.
#[derive(Debug)]
pub struct MapLocaliser {
    sessions: Vec<Mutex<Network>>,
    contract: NetworkContract,
    table: InstanceTable,
    map_camera: Camera,
    ransac: RansacOptions,
    min_probability: Option<f32>,
    refine: Option<LabelAlignOptions>,
    cuboids: Vec<Cuboid>,
    source: PathBuf,
}

impl MapLocaliser {
    /// The map's network bytes and contract, after the checks that need no
    /// network loaded: a map without a network, and `min_probability` for
    /// a layout without labels, are refused.
    pub fn check(
        map: &GMap,
        min_probability: Option<f32>,
    ) -> Result<(&[u8], &NetworkContract), MapLocaliserError> {
        let (Some(onnx), Some(contract)) = (map.network_onnx(), map.network_contract()) else {
            return Err(MapLocaliserError::NoNetwork {
                map: map.source().to_path_buf(),
            });
        };
        let layout = contract.output_layout;
        if let Some(p) = min_probability
            && !layout.has_labels()
        {
            return Err(MapLocaliserError::NoLabelProbabilities {
                map: map.source().to_path_buf(),
                min_probability: p,
                layout,
                description: layout.describe(contract.num_labels),
            });
        }
        Ok((onnx, contract))
    }

    /// The pose refinement of a run on `map`: `choice`, else the map's
    /// default (`ransac.label_align`); `Refine::Labels` on a map without a
    /// default takes [`LabelAlignOptions::default`]. `None`: RANSAC's pose
    /// as it is. Needs no network (the oracle uses it too).
    ///
    /// # Errors
    /// [`MapLocaliserError::Map`] for an invalid `ransac.label_align`,
    /// [`MapLocaliserError::NoCuboids`] when a refinement would run on a map
    /// without cuboids.
    pub fn refine_options(
        map: &GMap,
        choice: Option<Refine>,
    ) -> Result<Option<LabelAlignOptions>, MapLocaliserError> {
        let from_map = map.label_align_options()?;
        let options = match choice {
            Some(Refine::None) => None,
            Some(Refine::Labels) => Some(from_map.unwrap_or_default()),
            None => from_map,
        };
        if options.is_some() && map.cuboids().is_none_or(<[_]>::is_empty) {
            return Err(MapLocaliserError::NoCuboids {
                map: map.source().to_path_buf(),
            });
        }
        Ok(options)
    }

    /// Opens `map`'s network: [`check`](Self::check), the map's RANSAC
    /// options, then `options.sessions` network sessions.
    pub fn open(map: &GMap, options: &MapLocaliserOptions) -> Result<Self, MapLocaliserError> {
        let (onnx, contract) = Self::check(map, options.min_probability)?;
        let ransac = map.ransac_options()?;
        let refine = Self::refine_options(map, options.refine)?;
        let source = map.source().to_path_buf();
        let name = source.display().to_string();
        let network_options = NetworkOptions {
            intra_threads: options.intra_threads,
            spin: options.spin,
        };
        let sessions = (0..options.sessions.max(1))
            .map(|_| {
                Network::from_bytes(onnx, &name, contract.clone(), &network_options).map(Mutex::new)
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(|source| MapLocaliserError::Network {
                map: map.source().to_path_buf(),
                source,
            })?;
        Ok(Self {
            sessions,
            contract: contract.clone(),
            table: map.instance_table(),
            map_camera: *map.camera(),
            ransac,
            min_probability: options.min_probability,
            cuboids: if refine.is_some() {
                map.cuboids().unwrap_or(&[]).to_vec()
            } else {
                Vec::new()
            },
            refine,
            source,
        })
    }

    /// The network sessions (one query at a time each).
    pub fn sessions(&self) -> &[Mutex<Network>] {
        &self.sessions
    }

    /// The first session, locked.
    pub fn network(&self) -> MutexGuard<'_, Network> {
        self.sessions[0]
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
    }

    /// The network contract.
    pub fn contract(&self) -> &NetworkContract {
        &self.contract
    }

    /// The contract's output layout.
    pub fn layout(&self) -> OutputLayout {
        self.contract.output_layout
    }

    /// The map's instance table (unwhitening).
    pub fn table(&self) -> &InstanceTable {
        &self.table
    }

    /// The map's camera.
    pub fn map_camera(&self) -> &Camera {
        &self.map_camera
    }

    /// The map's RANSAC options (what `gucr map ransac` set).
    pub fn ransac(&self) -> &RansacOptions {
        &self.ransac
    }

    /// The pose refinement after RANSAC as it runs (`None`: off).
    pub fn refine(&self) -> Option<&LabelAlignOptions> {
        self.refine.as_ref()
    }

    /// The map's cuboids (empty when the refinement is off).
    pub fn cuboids(&self) -> &[Cuboid] {
        &self.cuboids
    }

    /// Refines `out`'s pose with its predicted labels ([`refine_localised`])
    /// when the refinement is on, the layout has labels and RANSAC
    /// localised the image; `None` when it did not run. On an error
    /// RANSAC's pose is kept.
    pub fn refine_localisation(
        &self,
        out: &mut ImageLocalisation,
    ) -> Option<Result<LabelAlignReport, GeometryError>> {
        let options = self.refine.as_ref()?;
        if !out.layout.has_labels() {
            return None;
        }
        let loc = out.localised.as_mut().ok()?;
        let ransac = loc.result.pose;
        let refined = refine_localised(
            loc,
            &out.output_camera,
            &out.prediction.labels,
            &self.cuboids,
            options,
        );
        if refined.is_err() {
            loc.result.pose = ransac;
        }
        Some(refined)
    }

    /// The map file.
    pub fn source(&self) -> &std::path::Path {
        &self.source
    }

    /// The per-image options of `localise` with this map's
    /// `min_probability`.
    pub fn image_options(&self, localise: LocaliseOptions) -> ImageLocaliseOptions {
        ImageLocaliseOptions {
            mask: None,
            localise,
            min_probability: self.min_probability,
        }
    }

    /// Localises one image on the first session (see
    /// [`localise_image`]): `camera` is the query's camera at the image's
    /// size (`None`: an equirectangular panorama).
    pub fn localise(
        &self,
        image: ImageInput<'_>,
        camera: Option<&Camera>,
        options: &ImageLocaliseOptions,
    ) -> Result<ImageLocalisation, ModelError> {
        localise_image(&mut self.network(), image, camera, &self.table, options)
    }
}
