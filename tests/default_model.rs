//! The shipped GAT checkpoint (models/gat/, tracked in git) loads on a fresh clone with the
//! phrase encoder from scripts/setup-models.sh, and embeds a place graph.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use t2g::encode::gat::{EncoderFeatures, FnFeatures, GatEncoder, PhraseFeatures};
use t2g::encode::{DEFAULT_ENCODER_ID, DEFAULT_MODELS_DIR, OnnxPhraseEncoder};
use t2g::graph::{Edge, Node, SceneGraph};
use t2g::parse::RuleParser;

#[test]
fn shipped_checkpoint_loads_and_embeds() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let model = GatEncoder::load(root.join("models/gat"), DEFAULT_ENCODER_ID)
        .expect("models/gat holds the default checkpoint");
    assert_eq!(model.config().out_dim, 1024);
    let params = model.parameter_count();
    assert!(
        (2_000_000..=3_000_000).contains(&params),
        "{params} parameters"
    );
    let meta = model.training_meta().expect("training metadata");
    assert!(meta.validation.get("recall@5").is_some_and(|r| *r > 0.0));

    let encoder = OnnxPhraseEncoder::load(&root.join(DEFAULT_MODELS_DIR), None, 1)
        .expect("run scripts/setup-models.sh to install the phrase encoder");
    let features = EncoderFeatures(encoder);
    let graphs = vec![
        RuleParser::builtin()
            .parse("A red brick church next to a small park, across from a gas station"),
        RuleParser::builtin().parse("A gas station with a red canopy next to a white church"),
        RuleParser::builtin().parse("From left to right: 1. A tall palm tree; 2. A blue mailbox."),
    ];
    let z = model.embed(&graphs, &features).expect("embedding");
    assert_eq!(z.len(), 3);
    let fast = model.inference().expect("inference snapshot");
    let diff = max_abs_diff(&z, &fast.embed(&graphs, &features).expect("inference path"));
    assert!(
        diff <= 1e-5,
        "inference path vs forward: max abs diff {diff:e}"
    );
    for v in &z {
        let norm: f32 = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-4, "norm {norm}");
    }
    let cos = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>();
    // The two church-and-gas-station scenes are closer to each other than to the palm tree.
    assert!(
        cos(&z[0], &z[1]) > cos(&z[0], &z[2]),
        "{} vs {}",
        cos(&z[0], &z[1]),
        cos(&z[0], &z[2])
    );
}

/// Unit-norm 384-d pseudo-random phrase vectors under the shipped model's encoder id
/// (hash-seeded, so the same phrase always gets the same vector): the checkpoint can be
/// exercised exactly without ONNX Runtime.
fn fake_minilm() -> impl PhraseFeatures {
    FnFeatures::new(DEFAULT_ENCODER_ID, 384, |phrases: &[&str]| {
        Ok(phrases
            .iter()
            .map(|p| {
                let seed = p.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                    (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
                });
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let v: Vec<f32> = (0..384).map(|_| rng.random_range(-1.0f32..1.0)).collect();
                let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
                v.into_iter().map(|x| x / norm).collect()
            })
            .collect())
    })
}

/// A 16-node / 24-edge place graph, a graph with an isolated node and multi-edges, a one-node
/// graph and an empty graph.
fn fixture_graphs() -> Vec<SceneGraph> {
    const LABELS: [&str; 6] = [
        "building",
        "tree",
        "sign",
        "street light",
        "bench",
        "church",
    ];
    const ATTRS: [&str; 5] = ["red", "tall", "brick", "green", "old"];
    const RELS: [&str; 5] = ["left of", "right of", "behind", "next to", "across from"];
    let place = SceneGraph {
        nodes: (0..16)
            .map(|i| {
                Node::new(
                    i.to_string(),
                    LABELS[i % LABELS.len()],
                    vec![ATTRS[(i * 3) % ATTRS.len()].to_string()],
                )
            })
            .collect(),
        edges: (0..16)
            .map(|i| (i, (i + 1) % 16))
            .chain((0..8).map(|i| (i, i + 5)))
            .enumerate()
            .map(|(k, (s, t))| Edge::new(s.to_string(), t.to_string(), RELS[k % RELS.len()]))
            .collect(),
    };
    let multi = SceneGraph {
        nodes: vec![
            Node::new("a", "church", vec!["stone".into()]),
            Node::new("b", "tree", vec![]),
            Node::new("c", "sign", vec!["red".into(), "metal".into()]),
            Node::new("lonely", "fence", vec![]),
        ],
        edges: vec![
            Edge::new("a", "b", "left of"),
            Edge::new("a", "b", "next to"),
            Edge::new("a", "b", "left of"),
            Edge::new("c", "a", "in front of"),
        ],
    };
    let single = SceneGraph {
        nodes: vec![Node::new("x", "bench", vec!["wooden".into()])],
        edges: vec![],
    };
    vec![place, multi, single, SceneGraph::default()]
}

const EMBEDDINGS_FIXTURE: &str = "tests/fixtures/gat-default-embeddings.json";

/// The shipped checkpoint's embeddings of [`fixture_graphs`] as recorded from the candle
/// forward pass (`GatEncoder::forward`) before the inference path existed. Regenerate (only
/// when the checkpoint is retrained on purpose) with
/// `T2G_WRITE_GAT_FIXTURE=1 cargo test --test default_model`.
#[test]
fn shipped_checkpoint_reproduces_recorded_embeddings() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let model = GatEncoder::load(root.join("models/gat"), DEFAULT_ENCODER_ID).expect("checkpoint");
    let graphs = fixture_graphs();
    let features = fake_minilm();
    let forward = model.embed(&graphs, &features).expect("forward");
    let path = root.join(EMBEDDINGS_FIXTURE);
    if std::env::var_os("T2G_WRITE_GAT_FIXTURE").is_some() {
        // Serialised from the f32 vectors directly (shortest round-trip form, not via f64).
        let json = format!(
            "{{\"generator\": \"tests/default_model.rs (T2G_WRITE_GAT_FIXTURE=1), GatEncoder::forward\",\n \
             \"model\": \"models/gat\",\n \"embeddings\": {}}}\n",
            serde_json::to_string(&forward).expect("json")
        );
        std::fs::write(&path, json).expect("write");
        return;
    }
    let text = std::fs::read_to_string(&path).expect("fixture");
    let fixture: serde_json::Value = serde_json::from_str(&text).expect("fixture JSON");
    let recorded: Vec<Vec<f32>> =
        serde_json::from_value(fixture["embeddings"].clone()).expect("embeddings");
    assert_eq!(recorded.len(), graphs.len());
    assert!(
        recorded[3].iter().all(|&v| v == 0.0),
        "the empty graph embeds to 0"
    );
    let diff = max_abs_diff(&forward, &recorded);
    assert!(
        diff <= 1e-5,
        "candle forward vs recorded: max abs diff {diff:e}"
    );
    // The inference path gives the same embeddings with the shipped weights.
    let fast = model.inference().expect("inference snapshot");
    let embedded = fast.embed(&graphs, &features).expect("inference path");
    let diff = max_abs_diff(&embedded, &recorded);
    assert!(
        diff <= 1e-5,
        "inference path vs recorded: max abs diff {diff:e}"
    );
    for (g, want) in graphs.iter().zip(&recorded) {
        let alone = fast
            .embed(std::slice::from_ref(g), &features)
            .expect("one graph");
        let diff = max_abs_diff(&alone, std::slice::from_ref(want));
        assert!(diff <= 1e-5, "one graph alone: max abs diff {diff:e}");
    }
}

fn max_abs_diff(a: &[Vec<f32>], b: &[Vec<f32>]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| {
            assert_eq!(x.len(), y.len());
            x.iter().zip(y).map(|(p, q)| (p - q).abs())
        })
        .fold(0.0, f32::max)
}
