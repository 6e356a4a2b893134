//! City and dataset sizes: `tiny` for tests, `small` and `large` like the
//! paper's Small and Large `SceneCity`, `xlarge` (10,000 buildings) for
//! scale tests of the map and the engine.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::SynthConfig;
use super::city::CityParams;
use super::render::RenderOptions;
use super::trajectory::CameraRig;
use crate::dataset::ImageFormat;

/// A named configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// For tests: about 10 buildings, 40 database frames, 12 queries per
    /// set, 128x64 panoramas.
    Tiny,
    /// Like Small `SceneCity`: about 100 buildings, 1,146 database frames,
    /// 300 queries per set, 512x256.
    Small,
    /// Like Large `SceneCity`: about 800 buildings, 6,774 database frames,
    /// 1,000 queries per set, 512x256.
    Large,
    /// For scale tests: about 10,000 buildings on a 44 x 43 block grid, with
    /// database frames at Large's spacing along its drive (85,000: pass
    /// `--database-frames` for a map-scale test that does not render them
    /// all), 1,000 queries per set, 512x256.
    Xlarge,
}

impl Preset {
    /// All presets.
    pub const ALL: [Self; 4] = [Self::Tiny, Self::Small, Self::Large, Self::Xlarge];

    /// The preset's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Tiny => "tiny",
            Self::Small => "small",
            Self::Large => "large",
            Self::Xlarge => "xlarge",
        }
    }

    /// The configuration.
    pub fn config(self) -> SynthConfig {
        let base_city = CityParams {
            blocks_x: 4,
            blocks_y: 4,
            block_size_m: 78.0,
            spacing_jitter: 0.2,
            node_jitter_m: 3.0,
            missing_fraction: 0.1,
            diagonals: 1,
            road_width_m: 10.0,
            sidewalk_width_m: 3.5,
            target_buildings: 100,
            tree_spacing_m: 14.0,
            pole_spacing_m: 32.0,
            car_occupancy: 0.35,
            min_floors: 2,
            max_floors: 8,
        };
        let base = SynthConfig {
            name: self.name().to_string(),
            city: base_city.clone(),
            database_frames: 1146,
            query_frames: 300,
            width: 512,
            height: 256,
            othercam_width: 384,
            othercam_height: 192,
            rig: CameraRig::default(),
            othercam: super::OtherCamera {
                lateral_m: [0.4, 1.2],
                height_m: [0.4, 1.0],
                yaw_deg: 8.0,
                render: RenderOptions {
                    exposure: 0.82,
                    white_balance: [1.08, 1.0, 0.86],
                    gamma: 0.9,
                },
            },
            missing_fraction: 0.2,
            point_density_per_m2: 2.0,
            ground_point_density_per_m2: 0.25,
            image_format: ImageFormat::Png,
        };
        match self {
            Self::Tiny => SynthConfig {
                city: CityParams {
                    blocks_x: 2,
                    blocks_y: 2,
                    block_size_m: 60.0,
                    diagonals: 0,
                    missing_fraction: 0.0,
                    target_buildings: 10,
                    ..base_city
                },
                database_frames: 40,
                query_frames: 12,
                width: 128,
                height: 64,
                othercam_width: 96,
                othercam_height: 48,
                point_density_per_m2: 0.5,
                ..base
            },
            Self::Small => base,
            Self::Large => SynthConfig {
                city: CityParams {
                    blocks_x: 12,
                    blocks_y: 11,
                    missing_fraction: 0.12,
                    diagonals: 6,
                    target_buildings: 800,
                    max_floors: 10,
                    ..base_city
                },
                database_frames: 6774,
                query_frames: 1000,
                ..base
            },
            Self::Xlarge => SynthConfig {
                city: CityParams {
                    blocks_x: 44,
                    blocks_y: 43,
                    missing_fraction: 0.12,
                    diagonals: 60,
                    target_buildings: 10_000,
                    max_floors: 10,
                    ..base_city
                },
                database_frames: 85_000,
                query_frames: 1000,
                ..base
            },
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| format!("unknown preset {s:?}: use tiny, small, large or xlarge"))
    }
}
