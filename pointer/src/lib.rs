//! tracekit-pointer: learns a small gripper pointer for one rig from the dataset's own
//! annotated frames (projection, fit or imported points) and writes it as a standard ONNX
//! model with its model card, so `tracekit annotate --method model` runs it through ONNX
//! Runtime like any other pointer.
//!
//! `data` picks the trustworthy annotated frames and resizes them once; `augment` makes the
//! training crops (affine, colour, blur, noise, JPEG) and their heatmap targets; `net` is the
//! network (one layer list for candle and ONNX) and the peak decode; `train` the loop, the
//! held-out evaluation and the report; `onnx` the protobuf writer; `card` the model card.
//!
//! The surface is the re-exports below: [`load`] the frames, [`train()`] a network, write it
//! with [`to_onnx`]; [`check_camera`] and [`labels`] let a caller measure another pointer
//! against the same labels. Every module is implementation, to be reached through these root
//! paths.

#![warn(missing_docs)]

mod augment;
mod card;
mod data;
mod error;
mod net;
mod onnx;
mod train;

pub use data::{Label, Labelled, Sample, Selection, check_camera, labels, load};
pub use error::{Error, Result};
pub use train::{ErrorStats, Report, TrainOptions, Trained, train};

/// The ONNX file of a trained network: graph, weights and the card in the metadata entry
/// `tracekit.card`.
pub fn to_onnx(trained: &Trained) -> Result<Vec<u8>> {
    let params = trained.net.export()?;
    let card = card::card_toml(&trained.report);
    let report = serde_json::to_string(&trained.report).unwrap_or_default();
    Ok(onnx::model(&onnx::Graph {
        name: "tracekit_rig_pointer",
        input: card::INPUT,
        output: card::OUTPUT,
        size: trained.report.input_size as usize,
        layers: &trained.net.layers,
        params: &params,
        metadata: &[("tracekit.card", card), ("tracekit.training", report)],
        doc: "A gripper heatmap pointer trained by tracekit pointer train",
    }))
}
