//! The shipped GAT checkpoint (models/gat/, tracked in git) loads on a fresh clone with the
//! phrase encoder from scripts/setup-models.sh, and embeds a place graph.

use std::path::Path;

use t2g::encode::gat::{EncoderFeatures, GatEncoder};
use t2g::encode::{DEFAULT_ENCODER_ID, DEFAULT_MODELS_DIR, OnnxPhraseEncoder};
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
