//! Running the fixture networks with ONNX Runtime: outputs against the hand
//! computation, argmax and probabilities, strides, batches, and the models
//! the contract must refuse.

use crate::model_support::{TempDir, contract, conv_weights, fixtures, load};
use gucr_core::camera::Camera;
use gucr_core::model::{
    Edges, InputBatch, ModelError, Network, NetworkContract, NetworkOptions, RgbImage,
};

const L: usize = 4;

fn images() -> Vec<RgbImage> {
    vec![
        RgbImage::from_fn(8, 4, |x, y| [(30 * x) as u8, (60 * y) as u8, 128]),
        RgbImage::from_fn(8, 4, |x, y| {
            [255 - (20 * y) as u8, (x * y * 9) as u8, (31 * x) as u8]
        }),
        // Larger than the input: resized on the way in.
        RgbImage::from_fn(24, 12, |x, y| [(x * 10) as u8, (y * 20) as u8, 7]),
    ]
}

fn batch_of(c: &NetworkContract, images: &[RgbImage]) -> InputBatch {
    let mut batch = InputBatch::new(c);
    for image in images {
        batch
            .push(c, image, Edges::WrapHorizontally)
            .expect("preprocess");
    }
    batch
}

/// The 1x1 convolution by hand: `[L + 3][h * w]` for one preprocessed image.
fn conv_by_hand(planes: &[f32], hw: usize) -> Vec<Vec<f32>> {
    let (weights, bias) = conv_weights();
    weights
        .iter()
        .zip(&bias)
        .map(|(row, b)| {
            (0..hw)
                .map(|p| {
                    row[0] * planes[p] + row[1] * planes[hw + p] + row[2] * planes[2 * hw + p] + b
                })
                .collect()
        })
        .collect()
}

fn softmax_max(logits: &[f32]) -> (usize, f32) {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let arg = logits.iter().position(|&x| x == m).expect("finite logits");
    let s: f64 = logits.iter().map(|&x| f64::from(x - m).exp()).sum();
    (arg, (1.0 / s) as f32)
}

#[test]
fn conv1x1_output_equals_the_hand_computation() {
    let mut net = load("conv1x1");
    assert_eq!(net.static_batch(), None);
    let c = net.contract().clone();
    let batch = batch_of(&c, &images());
    let raw = net.infer(&batch).unwrap();
    let hw = 32;
    assert_eq!(raw.len(), 3 * (L + 3) * hw);
    let predictions = net.run(&batch).unwrap();
    assert_eq!(predictions.len(), 3);
    let mut labels_seen = [false; L];
    for (i, pred) in predictions.iter().enumerate() {
        let want = conv_by_hand(batch.image(i), hw);
        for (ch, plane) in want.iter().enumerate() {
            for (p, &v) in plane.iter().enumerate() {
                let got = raw[i * (L + 3) * hw + ch * hw + p];
                assert!(
                    (got - v).abs() < 1e-5,
                    "image {i} channel {ch} pixel {p}: {got} vs {v}"
                );
            }
        }
        assert_eq!((pred.width, pred.height), (8, 4));
        let pixels = pred.labels.iter().zip(&pred.probability);
        for (p, ((&label, &probability), xyz)) in
            pixels.zip(pred.whitened_xyz.chunks_exact(3)).enumerate()
        {
            let logits: Vec<f32> = want[..L].iter().map(|plane| plane[p]).collect();
            let (arg, prob) = softmax_max(&logits);
            assert_eq!(usize::from(label), arg, "image {i} pixel {p}");
            assert!((probability - prob).abs() < 1e-5);
            labels_seen[arg] = true;
            for (k, &v) in xyz.iter().enumerate() {
                assert!((v - want[L + k][p]).abs() < 1e-5);
            }
        }
    }
    assert!(
        labels_seen.iter().filter(|&&s| s).count() >= 3,
        "{labels_seen:?}"
    );
}

#[test]
fn stride_two_output_is_the_pooled_hand_computation() {
    let mut net = load("stride2");
    let c = net.contract().clone();
    assert_eq!((c.output_width(), c.output_height()), (4, 2));
    let batch = batch_of(&c, &images()[..2]);
    let predictions = net.run(&batch).unwrap();
    let raw = net.infer(&batch).unwrap();
    for (i, pred) in predictions.iter().enumerate() {
        let full = conv_by_hand(batch.image(i), 32);
        assert_eq!((pred.width, pred.height), (4, 2));
        for oy in 0..2 {
            for ox in 0..4 {
                let o = oy * 4 + ox;
                let pooled: Vec<f32> = full
                    .iter()
                    .map(|plane| {
                        let at = |x: usize, y: usize| plane[y * 8 + x];
                        (at(2 * ox, 2 * oy)
                            + at(2 * ox + 1, 2 * oy)
                            + at(2 * ox, 2 * oy + 1)
                            + at(2 * ox + 1, 2 * oy + 1))
                            / 4.0
                    })
                    .collect();
                for (ch, v) in pooled.iter().enumerate() {
                    let got = raw[i * 7 * 8 + ch * 8 + o];
                    assert!((got - v).abs() < 1e-5, "{got} vs {v}");
                }
                let (arg, prob) = softmax_max(&pooled[..L]);
                assert_eq!(usize::from(pred.labels[o]), arg);
                assert!((pred.probability[o] - prob).abs() < 1e-5);
                assert!((pred.whitened_xyz[3 * o + 2] - pooled[L + 2]).abs() < 1e-5);
            }
        }
    }
    assert_eq!(
        c.output_camera(&Camera::equirectangular(1920, 960)),
        Camera::equirectangular(4, 2)
    );
}

#[test]
fn a_model_with_the_wrong_channel_count_is_refused() {
    for model in ["conv1x1_wrong_channels", "dynamic_wrong_channels"] {
        let path = fixtures().join(format!("{model}.onnx"));
        let err =
            Network::from_file(&path, contract(model), &NetworkOptions::default()).unwrap_err();
        let ModelError::ContractMismatch {
            contract: said,
            model: has,
            ..
        } = &err
        else {
            panic!("{model}: {err:?}");
        };
        assert!(
            said.starts_with('7') && said.contains("4 labels + 3"),
            "{said}"
        );
        assert_eq!(has, "6");
        assert!(err.to_string().contains("channels"), "{err}");
    }
}

#[test]
fn contract_mismatches_are_refused_at_load() {
    // A contract for another input size.
    let wrong_size = NetworkContract {
        input_width: 16,
        ..contract("conv1x1")
    };
    let err = Network::from_file(
        &fixtures().join("conv1x1.onnx"),
        wrong_size,
        &NetworkOptions::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("width"), "{err}");
    assert!(
        err.to_string().contains("16") && err.to_string().contains('8'),
        "{err}"
    );
    // A stride the model does not have.
    let err = Network::from_file(
        &fixtures().join("conv1x1.onnx"),
        contract("stride2"),
        &NetworkOptions::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("stride 2"), "{err}");
    // Names.
    let renamed = NetworkContract {
        input_name: "input".into(),
        ..contract("conv1x1")
    };
    let err = Network::from_file(
        &fixtures().join("conv1x1.onnx"),
        renamed,
        &NetworkOptions::default(),
    )
    .unwrap_err();
    assert!(
        matches!(&err, ModelError::MissingTensor { kind: "input", available, .. } if available == &["image".to_owned()]),
        "{err:?}"
    );
}

#[test]
fn bad_model_bytes_and_paths_are_errors() {
    let err = Network::from_bytes(
        b"definitely not protobuf",
        "city.gmap",
        contract("conv1x1"),
        &NetworkOptions::default(),
    )
    .unwrap_err();
    assert!(matches!(err, ModelError::InvalidModel { .. }), "{err:?}");
    assert!(err.to_string().contains("city.gmap"), "{err}");
    // The same bytes as the file load like the file.
    let bytes = std::fs::read(fixtures().join("conv1x1.onnx")).unwrap();
    let net = Network::from_bytes(
        &bytes,
        "conv1x1",
        contract("conv1x1"),
        &NetworkOptions::default(),
    )
    .unwrap();
    assert_eq!(net.contract(), &contract("conv1x1"));
    let tmp = TempDir::new("network-truncated");
    let bytes = std::fs::read(fixtures().join("scene.onnx")).unwrap();
    let truncated = tmp.path().join("truncated.onnx");
    std::fs::write(&truncated, &bytes[..bytes.len() / 3]).unwrap();
    let err =
        Network::from_file(&truncated, contract("scene"), &NetworkOptions::default()).unwrap_err();
    assert!(matches!(err, ModelError::InvalidModel { .. }), "{err:?}");
    assert!(err.to_string().contains("truncated.onnx"), "{err}");
    let err = Network::from_file(
        &tmp.path().join("missing.onnx"),
        contract("scene"),
        &NetworkOptions::default(),
    )
    .unwrap_err();
    assert!(matches!(err, ModelError::ModelRead { .. }), "{err:?}");
}

#[test]
fn dynamic_models_take_the_contract_size_and_thread_options() {
    let c = NetworkContract {
        input_width: 24,
        input_height: 12,
        ..contract("dynamic")
    };
    let path = fixtures().join("dynamic.onnx");
    let options = NetworkOptions {
        intra_threads: 1,
        ..NetworkOptions::default()
    };
    let mut net = Network::from_file(&path, c.clone(), &options).unwrap();
    let batch = batch_of(&c, &images());
    let predictions = net.run(&batch).unwrap();
    assert_eq!(predictions.len(), 3);
    for (i, pred) in predictions.iter().enumerate() {
        assert_eq!(pred.pixels(), 24 * 12);
        let want = conv_by_hand(batch.image(i), 24 * 12);
        for p in (0..24 * 12).step_by(17) {
            assert!((pred.whitened_xyz[3 * p] - want[L][p]).abs() < 1e-5);
        }
    }
    // A batch of another size is refused before ONNX Runtime sees it.
    let small = batch_of(&contract("conv1x1"), &images()[..1]);
    let err = net.run(&small).unwrap_err();
    assert!(matches!(err, ModelError::WrongShape { .. }), "{err:?}");
    // An empty batch is no work.
    assert!(net.run(&InputBatch::new(&c)).unwrap().is_empty());
}

#[test]
fn networks_move_between_threads() {
    fn send<T: Send + Sync>(_: &T) {}
    let mut net = load("conv1x1");
    send(&net);
    let c = net.contract().clone();
    let batch = batch_of(&c, &images()[..1]);
    let here = net.run(&batch).unwrap();
    let there = std::thread::spawn(move || net.run(&batch).unwrap())
        .join()
        .unwrap();
    assert_eq!(here, there);
}

#[test]
fn a_fixed_batch_model_runs_any_number_of_images() {
    let mut net = load("scene");
    assert_eq!(net.static_batch(), Some(1));
    let c = net.contract().clone();
    let grey = RgbImage::filled(64, 32, [100, 100, 100]);
    let batch = batch_of(&c, &[grey.clone(), grey.clone(), grey]);
    let predictions = net.run(&batch).unwrap();
    assert_eq!(predictions.len(), 3);
    assert_eq!(predictions[0], predictions[2]);
    assert_eq!((predictions[0].width, predictions[0].height), (32, 16));
    // A wrong contract for the same model: labels 4, so 7 channels, model 6.
    let err = Network::from_file(
        &fixtures().join("scene.onnx"),
        NetworkContract { num_labels: 4, ..c },
        &NetworkOptions::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("channels"), "{err}");
}

#[test]
fn a_model_that_names_an_external_data_file_is_refused_before_onnx_runtime_reads_it() {
    // Protobuf merges repeated fields of concatenated messages: appending a
    // ModelProto whose graph holds one more initializer, with its data in
    // `../../etc/passwd`, gives the fixture that initializer.
    fn field(number: u8, body: &[u8]) -> Vec<u8> {
        assert!(body.len() < 128 && number < 16);
        let mut out = vec![number << 3 | 2, body.len() as u8];
        out.extend_from_slice(body);
        out
    }
    let mut entry = field(1, b"location");
    entry.extend(field(2, b"../../etc/passwd"));
    let mut tensor = field(8, b"stolen");
    tensor.extend(field(13, &entry));
    tensor.extend([14 << 3, 1]); // data_location: EXTERNAL
    let mut bytes = std::fs::read(fixtures().join("conv1x1.onnx")).unwrap();
    bytes.extend(field(7, &field(5, &tensor)));
    let err = Network::from_bytes(
        &bytes,
        "shared.gmap",
        contract("conv1x1"),
        &NetworkOptions::default(),
    )
    .unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, ModelError::InvalidModel { .. }), "{err:?}");
    assert!(
        text.contains("shared.gmap") && text.contains("`stolen`") && text.contains("etc/passwd"),
        "{text}"
    );
}
