//! The ONNX adapters behind the `memory` crate's traits (run with `--features memory`).
#![cfg(feature = "memory")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::PathBuf;
use std::sync::Arc;

use gfm::clip::{ClipImageEncoder, ClipTextEncoder, ClipTokenizer};
use gfm::segmenter::{SegmenterConfig, TextSegmenter};
use memory::{ImageEncoder, Segmenter, TextEncoder};

fn bpe() -> PathBuf {
    let script = common::root().join("gfm/tests/peers/clip_peer.py");
    let out: serde_json::Value =
        serde_json::from_str(&common::run_python(&script, &["tokens", "x"])).unwrap();
    PathBuf::from(out["bpe"].as_str().unwrap())
}

#[test]
fn adapters_implement_memory_traits() {
    let rt = common::runtime();
    let dir = common::models_dir("memory");
    let tok = Arc::new(ClipTokenizer::from_file(&bpe()).unwrap());
    let image = ClipImageEncoder::new(rt.load(&dir.join("tiny_clip_image.onnx")).unwrap()).unwrap();
    let text = ClipTextEncoder::new(
        rt.load(&dir.join("tiny_clip_text.onnx")).unwrap(),
        tok.clone(),
    )
    .unwrap();
    let seg = TextSegmenter::new(
        rt.load(&dir.join("tiny_sam.onnx")).unwrap(),
        tok,
        SegmenterConfig::default(),
    )
    .unwrap();
    let img = memory::RgbImage::new(
        20,
        16,
        (0..20 * 16 * 3).map(|i| ((i * 13) % 256) as u8).collect(),
    )
    .unwrap();
    let e = ImageEncoder::encode_image(&image, &img).unwrap();
    let t = TextEncoder::encode_text(&text, "stove").unwrap();
    assert_eq!((ImageEncoder::dim(&image), e.len()), (8, 8));
    assert_eq!((TextEncoder::dim(&text), t.len()), (8, 8));
    let masks = Segmenter::segment(&seg, "stove knob", &img).unwrap();
    let direct = seg
        .segment(
            "stove knob",
            &gfm::RgbImage::new(20, 16, img.data.clone()).unwrap(),
        )
        .unwrap();
    assert_eq!(masks.len(), direct.len());
    for (m, d) in masks.iter().zip(&direct) {
        assert_eq!(m.score, d.score);
        assert_eq!(m.mask.data, d.mask);
    }
}
