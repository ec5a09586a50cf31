//! The ONNX phrase encoder against Python reference vectors, batching, padding, caching and
//! load-time errors.
//!
//! These tests need the encoder files: run `scripts/setup-models.sh` first (CI does). They fail,
//! saying so, when `models/encoder/` is missing.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use serde::Deserialize;
use t2g::encode::{
    CachedEncoder, EncodeError, MINILM_DIM, OnnxPhraseEncoder, PhraseEncoder, cosine,
};

fn models_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/encoder");
    assert!(
        dir.join("manifest.json").is_file(),
        "the phrase-encoder tests need the model files in {}: run scripts/setup-models.sh first",
        dir.display()
    );
    dir
}

/// The reference-precision model (`model.onnx`: int8 weights, fp32 compute), whose vectors
/// the Python reference fixes; one for the whole test binary (a session takes ~0.5 s).
fn encoder() -> &'static OnnxPhraseEncoder {
    static ENCODER: OnceLock<OnnxPhraseEncoder> = OnceLock::new();
    ENCODER.get_or_init(|| {
        OnnxPhraseEncoder::load_reference(&models_dir(), 2)
            .unwrap_or_else(|e| panic!("loading the reference encoder failed: {e}"))
    })
}

/// The served model (the manifest's `model`: `model-dq8.onnx`, int8 matmuls).
fn served() -> &'static OnnxPhraseEncoder {
    static ENCODER: OnceLock<OnnxPhraseEncoder> = OnceLock::new();
    ENCODER.get_or_init(|| {
        OnnxPhraseEncoder::load(&models_dir(), None, 2)
            .unwrap_or_else(|e| panic!("loading the served encoder failed: {e}"))
    })
}

#[derive(Deserialize)]
struct Reference {
    dim: usize,
    items: Vec<Item>,
}

#[derive(Deserialize)]
struct Item {
    phrase: String,
    vector: Vec<f32>,
    /// The original fp32 all-MiniLM-L6-v2 (sentence-transformers' model) for this phrase.
    fp32_vector: Vec<f32>,
}

fn reference() -> Reference {
    serde_json::from_str(include_str!("fixtures/encoder-reference.json")).expect("fixture")
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn id_and_dim() {
    let e = encoder();
    assert_eq!(e.id(), "all-MiniLM-L6-v2-int8");
    assert_eq!(e.dim(), MINILM_DIM);
    assert_eq!(e.encode(&[]).unwrap(), Vec::<Vec<f32>>::new());
    let s = served();
    assert_eq!(s.id(), "all-MiniLM-L6-v2-dq8");
    assert!(
        s.model_path().ends_with("model-dq8.onnx"),
        "{:?}",
        s.model_path()
    );
    assert_eq!(s.dim(), MINILM_DIM);
}

/// The served int8-matmul model against the reference: close, not equal. The bound is loose
/// on purpose: activations are quantised per call, and the CPU's integer kernel (VNNI or AVX2)
/// only changes float rounding after exact integer sums (7-bit weights). What matters is
/// retrieval, held by `served_model_keeps_retrieval_quality`.
#[test]
fn served_model_stays_close_to_the_reference() {
    let r = reference();
    let phrases: Vec<&str> = r.items.iter().map(|i| i.phrase.as_str()).collect();
    let vectors = served().encode(&phrases).unwrap();
    let cosines: Vec<f32> = vectors
        .iter()
        .zip(&r.items)
        .map(|(v, i)| cosine(v, &i.vector))
        .collect();
    let min = cosines.iter().copied().fold(1.0, f32::min);
    let mean = cosines.iter().sum::<f32>() / cosines.len() as f32;
    println!("served vs reference: min cosine {min:.5}, mean {mean:.5}");
    assert!(min > 0.95, "{cosines:?}");
    assert!(mean > 0.98, "{cosines:?}");
}

/// Dynamic quantisation scales a call's activations by its whole batch, so the served model
/// runs each phrase alone: a phrase's vector is the same whatever it is encoded with.
#[test]
fn served_vectors_do_not_depend_on_the_batch() {
    let s = served();
    let alone = s.encode_one("green bench").unwrap();
    let long = "a very long description of an old stone church with a tall clock tower";
    let batch = s.encode(&[long, "green bench", "left of"]).unwrap();
    assert_eq!(alone, batch[1]);
}

/// With two sessions, one call's phrases run on two threads at once: the vectors, and their
/// order, are those of each phrase encoded alone on one session.
#[test]
fn phrases_spread_over_sessions_give_the_same_vectors_in_order() {
    let two = OnnxPhraseEncoder::load_with(
        &models_dir(),
        &t2g::encode::OnnxOptions {
            threads: 1,
            sessions: 2,
            ..Default::default()
        },
    )
    .unwrap_or_else(|e| panic!("loading the served encoder with 2 sessions failed: {e}"));
    let phrases: Vec<String> = (0..23)
        .map(|i| {
            format!(
                "{} {i}",
                ["red brick church", "left of", "tall palm tree"][i % 3]
            )
        })
        .collect();
    let refs: Vec<&str> = phrases.iter().map(String::as_str).collect();
    let spread = two.encode(&refs).unwrap();
    assert_eq!(spread.len(), refs.len());
    for (p, v) in refs.iter().zip(&spread) {
        assert_eq!(v, &served().encode_one(p).unwrap(), "{p:?}");
    }
}

/// Recall@K of ranking the validation places by the mean of their node-phrase vectors.
fn mean_phrase_recall(encoder: &OnnxPhraseEncoder) -> (f64, f64) {
    use t2g::encode::gat::EncoderFeatures;
    use t2g::eval::methods::{embedding_scores, mean_phrase_embeddings};
    use t2g::eval::recall::{GroundTruth, recall_at_k, top_k};
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/street360loc");
    let builder = t2g::place::PlaceBuilder::from_config(&Default::default()).unwrap();
    let side = |name: &str| {
        let path = data.join(name);
        assert!(path.is_file(), "this test needs {}", path.display());
        t2g::eval::dataset::Side::load(&path, &builder).unwrap()
    };
    let (database, queries) = (side("val-database.jsonl"), side("val-queries.jsonl"));
    let features = EncoderFeatures(CachedEncoder::new(encoder, 100_000));
    let db = mean_phrase_embeddings(&database.graphs, &features).unwrap();
    let q = mean_phrase_embeddings(&queries.graphs, &features).unwrap();
    let rankings: Vec<Vec<usize>> = embedding_scores(&db, &q)
        .iter()
        .map(|row| top_k(row, 5))
        .collect();
    let truth = GroundTruth::new(&database.locations(), &queries.locations(), 25.0);
    let r = recall_at_k(&rankings, &truth, &[1, 5]);
    (r.recall[&1], r.recall[&5])
}

/// The speed-up may not cost retrieval: on the 500 validation queries (4 frames), ranking by
/// mean phrase vectors with the served model stays within 1.5 points of the reference model
/// at R@1 and R@5 (measured: see the encoder section of docs/benchmarks.md). The GAT is
/// trained on the served model's vectors; `t2g eval` holds the served ranking's recall.
#[test]
fn served_model_keeps_retrieval_quality() {
    let (ref1, ref5) = mean_phrase_recall(encoder());
    let (s1, s5) = mean_phrase_recall(served());
    println!("mean-phrase R@1/R@5: reference {ref1:.1}/{ref5:.1}, served {s1:.1}/{s5:.1}");
    assert!(s1 >= ref1 - 1.5, "R@1 {s1:.1} vs reference {ref1:.1}");
    assert!(s5 >= ref5 - 1.5, "R@5 {s5:.1} vs reference {ref5:.1}");
}

#[test]
fn matches_python_reference() {
    let r = reference();
    assert_eq!(r.dim, MINILM_DIM);
    let e = encoder();
    let mut worst_cos = 1f32;
    let mut worst_diff = 0f32;
    for item in &r.items {
        let v = e.encode_one(&item.phrase).unwrap();
        assert_eq!(v.len(), r.dim);
        let c = cosine(&v, &item.vector);
        let d = max_abs_diff(&v, &item.vector);
        let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-5, "{:?}: norm {norm}", item.phrase);
        assert!(c > 0.9999, "{:?}: cosine {c}", item.phrase);
        assert!(d < 1e-4, "{:?}: max abs diff {d}", item.phrase);
        worst_cos = worst_cos.min(c);
        worst_diff = worst_diff.max(d);
    }
    println!(
        "parity over {} phrases: min cosine {worst_cos:.7}, max abs diff {worst_diff:.3e}",
        r.items.len()
    );
    // The same in one batch (different padding per row).
    let phrases: Vec<&str> = r.items.iter().map(|i| i.phrase.as_str()).collect();
    let batch = e.encode(&phrases).unwrap();
    for (v, item) in batch.iter().zip(&r.items) {
        assert!(max_abs_diff(v, &item.vector) < 1e-4, "{:?}", item.phrase);
    }
}

/// The int8 export against the original fp32 model: close, not identical (quantisation).
#[test]
fn close_to_the_fp32_sentence_transformers_model() {
    let r = reference();
    let e = encoder();
    let phrases: Vec<&str> = r.items.iter().map(|i| i.phrase.as_str()).collect();
    let vectors = e.encode(&phrases).unwrap();
    let cosines: Vec<f32> = vectors
        .iter()
        .zip(&r.items)
        .map(|(v, i)| cosine(v, &i.fp32_vector))
        .collect();
    let min = cosines.iter().copied().fold(1.0, f32::min);
    let mean = cosines.iter().sum::<f32>() / cosines.len() as f32;
    println!("int8 vs fp32 model: min cosine {min:.5}, mean {mean:.5}");
    assert!(min > 0.995, "{cosines:?}");
    assert!(mean > 0.999, "{cosines:?}");
}

#[test]
fn batch_equals_single_and_keeps_order_across_chunks() {
    let e = encoder();
    let base = [
        "red brick building",
        "left of",
        "tall palm tree",
        "white metal street light on the corner of the plaza",
        "across from",
        "green bench",
        "next to",
    ];
    // 75 phrases: three chunks of 32, 32, 11.
    let phrases: Vec<String> = (0..75)
        .map(|i| format!("{} {}", base[i % base.len()], i / base.len()))
        .collect();
    let refs: Vec<&str> = phrases.iter().map(String::as_str).collect();
    let batched = e.encode(&refs).unwrap();
    assert_eq!(batched.len(), refs.len());
    for (p, v) in refs.iter().zip(&batched) {
        let single = e.encode_one(p).unwrap();
        let d = max_abs_diff(v, &single);
        assert!(d < 1e-5, "{p:?}: batch vs single max abs diff {d}");
    }
}

#[test]
fn padding_does_not_change_the_vector() {
    let e = encoder();
    let alone = e.encode_one("left of").unwrap();
    let long = "a very long description of an old stone church with a tall clock tower, \
                a bakery, a red mailbox and a row of plane trees along the street";
    let padded = e.encode(&[long, "left of", long]).unwrap();
    let d = max_abs_diff(&alone, &padded[1]);
    assert!(d < 1e-5, "padded vs alone: {d}");
}

#[test]
fn phrases_are_not_padded_and_long_ones_are_truncated() {
    let e = encoder();
    // [CLS] left of [SEP]: no padding to tokenizer.json's 128.
    assert_eq!(e.token_count("left of").unwrap(), 4);
    assert_eq!(e.token_count("red brick building").unwrap(), 5);
    let long = "tree ".repeat(300);
    assert_eq!(e.token_count(&long).unwrap(), 128);
}

#[test]
fn similar_phrases_are_closer() {
    let e = encoder();
    let v = e
        .encode(&["left of", "to the left of", "red brick building"])
        .unwrap();
    assert!(cosine(&v[0], &v[1]) > cosine(&v[0], &v[2]));
}

#[test]
fn cache_hits_return_identical_vectors_and_count() {
    let cached = CachedEncoder::new(encoder(), 16);
    assert_eq!(cached.id(), encoder().id());
    let first = cached.encode(&["tall palm tree", "left of"]).unwrap();
    let s = cached.stats();
    assert_eq!((s.hits, s.misses, s.len), (0, 2, 2));
    let again = cached
        .encode(&["left of", "tall palm tree", "red brick building"])
        .unwrap();
    assert_eq!(again[0], first[1]);
    assert_eq!(again[1], first[0]);
    let s = cached.stats();
    assert_eq!((s.hits, s.misses, s.len, s.capacity), (2, 3, 3, 16));
    assert_eq!(
        again[2],
        encoder().encode_one("red brick building").unwrap()
    );
}

#[test]
fn empty_directory_names_the_missing_file() {
    let dir = tempfile::tempdir().unwrap();
    let err = OnnxPhraseEncoder::load(dir.path(), None, 1).unwrap_err();
    match &err {
        EncodeError::MissingFile { path, .. } => assert_eq!(path, &dir.path().join("model.onnx")),
        other => panic!("expected MissingFile, got {other:?}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("model.onnx"), "{msg}");
    assert!(msg.contains("scripts/setup-models.sh"), "{msg}");
}

/// A directory with the real tokenizer and `model` as model.onnx.
fn dir_with_model(model: &[u8]) -> tempfile::TempDir {
    let src = models_dir();
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        src.join("tokenizer.json"),
        dir.path().join("tokenizer.json"),
    )
    .unwrap();
    std::fs::write(dir.path().join("model.onnx"), model).unwrap();
    dir
}

#[test]
fn missing_tokenizer_and_runtime_are_named() {
    let src = models_dir();
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(src.join("model.onnx"), dir.path().join("model.onnx")).unwrap();
    let err = OnnxPhraseEncoder::load(dir.path(), None, 1).unwrap_err();
    assert!(
        matches!(&err, EncodeError::MissingFile { path, .. } if path.ends_with("tokenizer.json")),
        "{err:?}"
    );

    std::fs::copy(
        src.join("tokenizer.json"),
        dir.path().join("tokenizer.json"),
    )
    .unwrap();
    let lib = dir.path().join("no-such-libonnxruntime.so");
    let err = OnnxPhraseEncoder::load(dir.path(), Some(&lib), 1).unwrap_err();
    assert!(
        matches!(&err, EncodeError::MissingFile { path, .. } if path == &lib),
        "{err:?}"
    );
    assert!(err.to_string().contains("scripts/setup-models.sh"));
}

#[test]
fn corrupt_model_is_a_clear_error() {
    let dir = dir_with_model(b"this is not an ONNX model");
    let lib = models_dir().join("libonnxruntime.so.1.32.0");
    let err = OnnxPhraseEncoder::load(dir.path(), Some(&lib), 1).unwrap_err();
    assert!(
        matches!(&err, EncodeError::Model { path, .. } if path.ends_with("model.onnx")),
        "{err:?}"
    );
    assert!(
        err.to_string().contains("cannot load the ONNX model"),
        "{err}"
    );
}

#[test]
fn dimension_mismatch_is_detected_at_load() {
    let err = OnnxPhraseEncoder::load_with_expected_dim(&models_dir(), None, 1, 768).unwrap_err();
    match err {
        EncodeError::DimensionMismatch {
            expected, actual, ..
        } => assert_eq!((expected, actual), (768, 384)),
        other => panic!("expected DimensionMismatch, got {other:?}"),
    }
}
