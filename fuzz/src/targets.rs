//! The readers under test and their seeds, all made by the project itself:
//! a tiny synthetic city (3 database frames), its map (with and without a
//! network), its OpenSfM and COLMAP exports, and fixture files.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use gucr_core::dataset::Dataset;
use gucr_core::import::dataset::{ExportFormat, export_dataset};
use gucr_core::import::{colmap, labels::read_label_png, opensfm};
use gucr_core::map::build::{MapBuildOptions, build_map};
use gucr_core::map::{GMap, NetworkInput};
use gucr_core::model::contract::{ChannelOrder, NetworkContract, OutputLayout, ResizeFilter};
use gucr_core::model::onnx_scan;
use gucr_core::palette::Palette;
use gucr_core::synth::{self, Preset};
use gucr_core::{npy, ply};

use crate::{Seed, Target, put};

const FIXTURES: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../crates/gucr-core/tests/fixtures"
);

/// The seed world: where the tiny city and its exports were written.
#[derive(Debug)]
pub struct Seeds {
    /// The scratch folder (the city, exports, per-target copies).
    pub root: PathBuf,
}

fn err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

fn read(path: &Path) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))
}

fn copy_tree(from: &Path, to: &Path) -> Result<(), String> {
    std::fs::create_dir_all(to).map_err(err)?;
    for entry in std::fs::read_dir(from).map_err(err)? {
        let entry = entry.map_err(err)?;
        let target = to.join(entry.file_name());
        if entry.file_type().map_err(err)?.is_dir() {
            copy_tree(&entry.path(), &target)?;
        } else {
            std::fs::copy(entry.path(), &target).map_err(err)?;
        }
    }
    Ok(())
}

/// Seeds of the files of `dir` named by `files` (relative paths).
fn file_seeds(dir: &Path, files: &[String]) -> Result<Vec<Seed>, String> {
    files
        .iter()
        .map(|f| {
            Ok(Seed {
                file: f.clone(),
                bytes: read(&dir.join(f))?,
            })
        })
        .collect()
}

impl Seeds {
    /// Makes the seed world under `root` (removed first).
    ///
    /// # Errors
    /// What failed, as text (the synthetic city, the map, an export).
    pub fn make(root: &Path) -> Result<Self, String> {
        let _ = std::fs::remove_dir_all(root);
        let mut config = Preset::Tiny.config();
        config.database_frames = 3;
        config.query_frames = 0;
        synth::generate(&config, 5, &root.join("city"), &|_, _| {}).map_err(err)?;
        let dataset = Dataset::open(root.join("city/database")).map_err(err)?;
        for (format, dir) in [
            (ExportFormat::OpenSfm, "opensfm"),
            (ExportFormat::ColmapText, "colmap-text"),
            (ExportFormat::ColmapBinary, "colmap-bin"),
        ] {
            export_dataset(&dataset, format, &root.join(dir)).map_err(err)?;
        }
        Ok(Self {
            root: root.to_path_buf(),
        })
    }

    fn database(&self) -> PathBuf {
        self.root.join("city/database")
    }
}

/// Every target, seeded from `seeds`.
///
/// # Errors
/// What failed while preparing a target's seeds.
pub fn all_targets(seeds: &Seeds) -> Result<Vec<Box<dyn Target>>, String> {
    Ok(vec![
        Box::new(GmapTarget::new(seeds)?),
        Box::new(FolderTarget::dataset(seeds)?),
        Box::new(FolderTarget::colmap(seeds, "colmap-bin", "bin")?),
        Box::new(FolderTarget::colmap(seeds, "colmap-text", "txt")?),
        Box::new(FolderTarget::opensfm(seeds)?),
        Box::new(FolderTarget::label_png(seeds)?),
        Box::new(FolderTarget::npy(seeds)?),
        Box::new(BytesTarget::ply(seeds)?),
        Box::new(BytesTarget::onnx()?),
        Box::new(BytesTarget::results()?),
        Box::new(BytesTarget::palette()?),
        Box::new(BytesTarget::http()),
    ])
}

/// `.gmap` files: the container, the manifest, every section, the ransac
/// options, the network contract and the ONNX external-data scan.
struct GmapTarget {
    seeds: Vec<Seed>,
}

impl GmapTarget {
    fn new(seeds: &Seeds) -> Result<Self, String> {
        let dataset = Dataset::open(seeds.database()).map_err(err)?;
        let cloud = dataset
            .load_point_cloud()
            .map_err(err)?
            .ok_or("the tiny city has no point cloud")?;
        let options = MapBuildOptions {
            no_points: true,
            ..MapBuildOptions::default()
        };
        let map = build_map(&dataset, "fuzz", &cloud, &options)
            .map_err(err)?
            .map;
        let onnx = read(&Path::new(FIXTURES).join("conv1x1.onnx"))?;
        let contract = NetworkContract {
            input_width: 64,
            input_height: 32,
            channel_order: ChannelOrder::Rgb,
            mean: NetworkInput::IMAGENET_MEAN,
            std: NetworkInput::IMAGENET_STD,
            resize: ResizeFilter::Area,
            num_labels: u32::try_from(map.labels().len()).map_err(err)?,
            output_layout: OutputLayout::LabelsThenXyzNchw,
            output_stride: 4,
            input_name: "image".into(),
            output_name: "head".into(),
        };
        let with_network = map
            .with_network(&onnx, contract, serde_json::json!({"by": "gucr-fuzz"}))
            .map_err(err)?;
        Ok(Self {
            seeds: vec![
                Seed {
                    file: "map.gmap".into(),
                    bytes: map.as_bytes().to_vec(),
                },
                Seed {
                    file: "network.gmap".into(),
                    bytes: with_network.as_bytes().to_vec(),
                },
            ],
        })
    }
}

impl Target for GmapTarget {
    fn name(&self) -> &'static str {
        "gmap"
    }
    fn seeds(&self) -> &[Seed] {
        &self.seeds
    }
    fn run(&mut self, _: &Seed, input: &[u8]) -> Result<(), String> {
        let map = GMap::from_bytes(input).map_err(err)?;
        let _ = map.info();
        map.ransac_options().map_err(err)?;
        if let Some(onnx) = map.network_onnx() {
            let external = onnx_scan::external_tensors(onnx).map_err(|e| e.0)?;
            if !external.is_empty() {
                return Err("external data".into());
            }
        }
        Ok(())
    }
}

/// What a folder target runs on its folder.
type FolderReader = fn(&Path) -> Result<(), String>;

/// A reader of files in a folder: each execution replaces one file of a
/// private copy of the seed folder, runs the reader on the folder, and the
/// next execution restores it first (so a panic leaves nothing behind).
struct FolderTarget {
    name: &'static str,
    dir: PathBuf,
    seeds: Vec<Seed>,
    reader: FolderReader,
    dirty: Option<usize>,
}

impl FolderTarget {
    fn new(
        name: &'static str,
        from: &Path,
        copy: PathBuf,
        files: &[String],
        reader: FolderReader,
    ) -> Result<Self, String> {
        let _ = std::fs::remove_dir_all(&copy);
        copy_tree(from, &copy)?;
        Ok(Self {
            name,
            seeds: file_seeds(&copy, files)?,
            dir: copy,
            reader,
            dirty: None,
        })
    }

    fn dataset(seeds: &Seeds) -> Result<Self, String> {
        let dataset = Dataset::open(seeds.database()).map_err(err)?;
        let rel = |p: PathBuf| {
            p.strip_prefix(dataset.root())
                .map(|r| r.display().to_string())
                .map_err(err)
        };
        let mut files: Vec<String> = ["dataset.json", "camera.json", "labels.json", "poses.json"]
            .iter()
            .map(|s| (*s).to_owned())
            .collect();
        files.push(rel(dataset.rgb_path(0))?);
        files.push(rel(dataset.labels_path(0))?);
        files.push(rel(dataset.depth_path(0))?);
        Self::new(
            "dataset",
            &seeds.database(),
            seeds.root.join("fuzz-dataset"),
            &files,
            |dir| {
                let ds = Dataset::open(dir).map_err(err)?;
                ds.check_frame_files().map_err(err)?;
                ds.load_rgb(0).map_err(err)?;
                ds.load_labels(0).map_err(err)?;
                ds.load_depth(0).map_err(err)?;
                ds.load_scene_coordinates(0).map_err(err)?;
                ds.load_mask().map_err(err)?;
                Ok(())
            },
        )
    }

    fn colmap(seeds: &Seeds, export: &str, ext: &str) -> Result<Self, String> {
        let files: Vec<String> = ["cameras", "images", "points3D"]
            .iter()
            .map(|f| format!("sparse/0/{f}.{ext}"))
            .collect();
        let reader: FolderReader = if ext == "bin" {
            |dir| {
                colmap::read_binary(&dir.join("sparse/0"))
                    .map(drop)
                    .map_err(err)
            }
        } else {
            |dir| {
                colmap::read_text(&dir.join("sparse/0"))
                    .map(drop)
                    .map_err(err)
            }
        };
        let name = if ext == "bin" {
            "colmap-binary"
        } else {
            "colmap-text"
        };
        Self::new(
            name,
            &seeds.root.join(export),
            seeds.root.join(format!("fuzz-{export}")),
            &files,
            reader,
        )
    }

    fn opensfm(seeds: &Seeds) -> Result<Self, String> {
        Self::new(
            "opensfm",
            &seeds.root.join("opensfm"),
            seeds.root.join("fuzz-opensfm"),
            &["reconstruction.json".to_owned()],
            |dir| {
                opensfm::read_all(&dir.join("reconstruction.json"))
                    .map(drop)
                    .map_err(err)
            },
        )
    }

    fn label_png(seeds: &Seeds) -> Result<Self, String> {
        let dataset = Dataset::open(seeds.database()).map_err(err)?;
        let dir = seeds.root.join("label-png-seed");
        std::fs::create_dir_all(&dir).map_err(err)?;
        std::fs::copy(dataset.labels_path(0), dir.join("labels.png")).map_err(err)?;
        Self::new(
            "label-png",
            &dir,
            seeds.root.join("fuzz-label-png"),
            &["labels.png".to_owned()],
            |dir| {
                read_label_png(&dir.join("labels.png"))
                    .map(drop)
                    .map_err(err)
            },
        )
    }

    fn npy(seeds: &Seeds) -> Result<Self, String> {
        let dir = seeds.root.join("npy-seed");
        std::fs::create_dir_all(&dir).map_err(err)?;
        let values: Vec<f64> = (0..30).map(|i| f64::from(i) * 0.5 - 3.0).collect();
        npy::write(&dir.join("points.npy"), &[10, 3], npy::Data::F64(&values)).map_err(err)?;
        Self::new(
            "npy",
            &dir,
            seeds.root.join("fuzz-npy"),
            &["points.npy".to_owned()],
            |dir| {
                npy::read_rows::<3>(&dir.join("points.npy"))
                    .map(drop)
                    .map_err(err)
            },
        )
    }
}

impl Target for FolderTarget {
    fn name(&self) -> &'static str {
        self.name
    }
    fn seeds(&self) -> &[Seed] {
        &self.seeds
    }
    fn run(&mut self, seed: &Seed, input: &[u8]) -> Result<(), String> {
        if let Some(k) = self.dirty.take() {
            put(&self.dir, &self.seeds[k].file, &self.seeds[k].bytes)?;
        }
        let k = self
            .seeds
            .iter()
            .position(|s| s.file == seed.file)
            .ok_or("unknown seed")?;
        self.dirty = Some(k);
        put(&self.dir, &seed.file, input)?;
        (self.reader)(&self.dir)
    }
}

/// What a bytes target runs on its input.
type BytesReader = fn(&[u8]) -> Result<(), String>;

/// A reader of bytes in memory.
struct BytesTarget {
    name: &'static str,
    seeds: Vec<Seed>,
    reader: BytesReader,
}

impl BytesTarget {
    fn ply(seeds: &Seeds) -> Result<Self, String> {
        let dataset = Dataset::open(seeds.database()).map_err(err)?;
        let mut cloud = dataset
            .load_point_cloud()
            .map_err(err)?
            .ok_or("the tiny city has no point cloud")?;
        // 200 points: small inputs mutate and parse fast.
        cloud.positions.truncate(200);
        cloud.colours.truncate(200);
        cloud.labels.truncate(200);
        let bytes = ply::ply_bytes(&cloud, Path::new("seed.ply")).map_err(err)?;
        Ok(Self {
            name: "ply",
            seeds: vec![Seed {
                file: "points.ply".into(),
                bytes,
            }],
            reader: |b| {
                ply::parse_ply(b, Path::new("fuzz.ply"))
                    .map(drop)
                    .map_err(err)
            },
        })
    }

    fn onnx() -> Result<Self, String> {
        let seeds = ["conv1x1", "scene", "stride2", "pose"]
            .iter()
            .map(|n| {
                Ok(Seed {
                    file: format!("{n}.onnx"),
                    bytes: read(&Path::new(FIXTURES).join(format!("{n}.onnx")))?,
                })
            })
            .collect::<Result<_, String>>()?;
        Ok(Self {
            name: "onnx-scan",
            seeds,
            reader: |b| {
                let found = onnx_scan::external_tensors(b).map_err(|e| e.0)?;
                if found.is_empty() {
                    Ok(())
                } else {
                    Err(format!("{} external tensors", found.len()))
                }
            },
        })
    }

    fn results() -> Result<Self, String> {
        let path = Path::new(FIXTURES).join("results-v0.1.0/poses.jsonl");
        Ok(Self {
            name: "poses-jsonl",
            seeds: vec![Seed {
                file: "poses.jsonl".into(),
                bytes: read(&path)?,
            }],
            reader: |b| {
                gucr_core::results::parse_records(
                    &String::from_utf8_lossy(b),
                    Path::new("fuzz/poses.jsonl"),
                )
                .map(drop)
                .map_err(err)
            },
        })
    }

    fn palette() -> Result<Self, String> {
        let seeds = ["camvid11", "cityscapes"]
            .iter()
            .map(|n| {
                let palette = Palette::builtin(n).map_err(err)?;
                Ok(Seed {
                    file: format!("{n}.json"),
                    bytes: serde_json::to_vec(&palette).map_err(err)?,
                })
            })
            .collect::<Result<_, String>>()?;
        Ok(Self {
            name: "palette-json",
            seeds,
            reader: |b| {
                let text = std::str::from_utf8(b).map_err(err)?;
                Palette::from_json(text).map(drop).map_err(err)
            },
        })
    }

    fn http() -> Self {
        let requests = [
            "GET /?map=data/map.gmap&results=data/results HTTP/1.1\r\nHost: 127.0.0.1:8080\r\nUser-Agent: x\r\nAccept: */*\r\n\r\n",
            "HEAD /data/results/poses.jsonl HTTP/1.1\r\nHost: localhost\r\n\r\n",
            "GET /data/query/q000.png HTTP/1.0\r\n\r\n",
        ];
        Self {
            name: "http-request",
            seeds: requests
                .iter()
                .enumerate()
                .map(|(i, r)| Seed {
                    file: format!("request-{i}"),
                    bytes: r.as_bytes().to_vec(),
                })
                .collect(),
            reader: |b| {
                let request = gucr_view::serve::read_request(&mut Cursor::new(b))
                    .map_err(|e| e.map_or_else(|| "io".to_owned(), |r| r.reason))?;
                let host = request.host.unwrap_or_default();
                let _ = gucr_view::serve::is_local_host(&host, 8080);
                let _ = request.target.split(['?', '#']).next();
                Ok(())
            },
        }
    }
}

impl Target for BytesTarget {
    fn name(&self) -> &'static str {
        self.name
    }
    fn seeds(&self) -> &[Seed] {
        &self.seeds
    }
    fn run(&mut self, _: &Seed, input: &[u8]) -> Result<(), String> {
        (self.reader)(input)
    }
}
