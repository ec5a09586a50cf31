//! GAT encoder: gradients, layer semantics, checkpoints, invariances, training.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use t2g::encode::gat::{
    Adjacency, FirstLayerCache, FnFeatures, GatConfig, GatConv, GatEncoder, GatError,
    HashedBagOfWords, PhraseFeatures, TrainConfig, Trainer, TrainingMeta, info_nce,
};
use t2g::graph::{Edge, Node, SceneGraph};

fn node(id: &str, label: &str, attrs: &[&str]) -> Node {
    Node::new(id, label, attrs.iter().map(|s| s.to_string()).collect())
}

fn graph(nodes: Vec<Node>, edges: &[(&str, &str, &str)]) -> SceneGraph {
    SceneGraph {
        nodes,
        edges: edges.iter().map(|&(s, t, r)| Edge::new(s, t, r)).collect(),
    }
}

/// Dense pseudo-random phrase vectors (hash-seeded), for gradient checks.
fn dense_features(dim: usize) -> impl PhraseFeatures {
    FnFeatures::new("dense-fake", dim, move |phrases: &[&str]| {
        Ok(phrases
            .iter()
            .map(|p| {
                let seed = p.bytes().fold(1469598103934665603u64, |h, b| {
                    (h ^ u64::from(b)).wrapping_mul(1099511628211)
                });
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect()
            })
            .collect())
    })
}

fn toy_graphs() -> Vec<SceneGraph> {
    vec![
        graph(
            vec![
                node("1", "building", &["tall", "brick"]),
                node("2", "tree", &[]),
                node("3", "sign", &["red"]),
            ],
            &[("1", "2", "left of"), ("3", "1", "on"), ("2", "3", "near")],
        ),
        graph(
            vec![
                node("a", "building", &["brick"]),
                node("b", "tree", &["green"]),
                node("c", "lamp", &[]),
                node("d", "sign", &[]),
            ],
            &[("a", "b", "left of"), ("c", "a", "in front of")],
        ),
        graph(vec![node("x", "bench", &["wooden"])], &[]),
        graph(
            vec![node("p", "church", &["stone"]), node("q", "tower", &[])],
            &[("p", "q", "behind"), ("q", "p", "above")],
        ),
    ]
}

fn tiny_config() -> GatConfig {
    GatConfig {
        in_dim: 3,
        edge_dim: 3,
        hidden: 2,
        heads: 2,
        layers: 2,
        out_dim: 4,
        ..GatConfig::default()
    }
}

// (1) Analytic gradients vs central finite differences, f64.
#[test]
fn gradients_match_finite_differences() {
    let features = dense_features(3);
    let model = GatEncoder::new_with(tiny_config(), "dense-fake", 7, DType::F64, &Device::Cpu)
        .expect("model");
    // Random (non-zero) biases too, so every parameter kind is exercised away from 0.
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for (name, var) in model.named_vars() {
        if name.ends_with("bias") {
            let v: Vec<f64> = (0..var.elem_count())
                .map(|_| rng.random_range(-0.5..0.5))
                .collect();
            var.set(&Tensor::from_vec(v, var.dims(), &Device::Cpu).unwrap())
                .unwrap();
        }
    }
    let graphs = toy_graphs();
    let batch = model.tensors(&graphs, &features).expect("batch");
    let loss = |m: &GatEncoder| -> f64 {
        info_nce(&m.forward(&batch).unwrap(), 0.5)
            .unwrap()
            .to_scalar::<f64>()
            .unwrap()
    };
    let l = info_nce(&model.forward(&batch).unwrap(), 0.5).unwrap();
    let grads = l.backward().unwrap();

    let h = 1e-5;
    let mut max_rel = 0f64;
    let mut worst = String::new();
    let mut checked = 0;
    for (name, var) in model.named_vars() {
        let grad = grads
            .get(var.as_tensor())
            .unwrap_or_else(|| panic!("no gradient for {name}"))
            .flatten_all()
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        let original = var.flatten_all().unwrap().to_vec1::<f64>().unwrap();
        let n = original.len();
        for &k in &[0, n / 2, n - 1] {
            let set = |delta: f64| {
                let mut v = original.clone();
                v[k] += delta;
                var.set(&Tensor::from_vec(v, var.dims(), &Device::Cpu).unwrap())
                    .unwrap();
            };
            set(h);
            let plus = loss(&model);
            set(-h);
            let minus = loss(&model);
            set(0.0);
            let numeric = (plus - minus) / (2.0 * h);
            let analytic = grad[k];
            let rel = (numeric - analytic).abs() / numeric.abs().max(analytic.abs()).max(1e-8);
            assert!(
                rel < 1e-4,
                "{name}[{k}]: analytic {analytic:e}, numeric {numeric:e}, rel {rel:e}"
            );
            if rel > max_rel {
                max_rel = rel;
                worst = format!("{name}[{k}] (analytic {analytic:e}, numeric {numeric:e})");
            }
            checked += 1;
        }
    }
    // Every kind: lin, lin_edge, att_src, att_dst, att_edge, bias (2 layers), projection.
    assert_eq!(checked, 3 * (6 * 2 + 2));
    println!("gradient check: {checked} entries, max relative error {max_rel:e} at {worst}");
}

// (2) One layer against a plain-Rust reference on a 3-node graph.
#[test]
fn single_layer_matches_hand_computation() {
    let (din, de, heads, c) = (2usize, 2usize, 2usize, 2usize);
    let x = [[1.0, -0.5], [0.3, 0.8], [-1.2, 0.4]];
    let edges: [(usize, usize); 3] = [(0, 1), (2, 1), (1, 2)];
    let attrs = [[0.5, 1.0], [-1.0, 0.2], [0.7, -0.3]];
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut rand_vec =
        |n: usize| -> Vec<f64> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
    let w = rand_vec(heads * c * din); // [H·C, in], row-major
    let we = rand_vec(heads * c * de);
    let (a_src, a_dst, a_edge) = (
        rand_vec(heads * c),
        rand_vec(heads * c),
        rand_vec(heads * c),
    );

    for concat in [true, false] {
        let bias = rand_vec(if concat { heads * c } else { c });
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F64, &Device::Cpu);
        let conv = GatConv::new(vb, din, de, heads, c, concat, 0.2).unwrap();
        let mut vm = varmap.clone();
        let t =
            |v: &[f64], shape: &[usize]| Tensor::from_vec(v.to_vec(), shape, &Device::Cpu).unwrap();
        // Weights are stored input-major: [in, H·C].
        let transpose = |m: &[f64], rows: usize, cols: usize| -> Vec<f64> {
            (0..cols)
                .flat_map(|j| (0..rows).map(move |i| m[i * cols + j]))
                .collect()
        };
        let (wt, wet) = (transpose(&w, heads * c, din), transpose(&we, heads * c, de));
        vm.set_one("lin.weight", t(&wt, &[din, heads * c])).unwrap();
        vm.set_one("lin_edge.weight", t(&wet, &[de, heads * c]))
            .unwrap();
        vm.set_one("att_src", t(&a_src, &[1, heads, c])).unwrap();
        vm.set_one("att_dst", t(&a_dst, &[1, heads, c])).unwrap();
        vm.set_one("att_edge", t(&a_edge, &[1, heads, c])).unwrap();
        vm.set_one("bias", t(&bias, &[bias.len()])).unwrap();

        let xt = t(&x.concat(), &[3, din]);
        let at = t(&attrs.concat(), &[3, de]);
        let src: Vec<u32> = edges.iter().map(|e| e.0 as u32).collect();
        let dst: Vec<u32> = edges.iter().map(|e| e.1 as u32).collect();
        let adj = Adjacency::with_self_loops(3, &src, &dst, &at).unwrap();
        let (out, alpha) = conv.forward_with_attention(&xt, &adj).unwrap();
        let out = out.to_vec2::<f64>().unwrap();
        let alpha = alpha.to_vec2::<f64>().unwrap();

        // Reference. Self-loop attributes: node 0 has no incoming edge → 0; node 1 → mean of
        // attrs 0 and 1; node 2 → attr 2.
        let mut all_edges: Vec<(usize, usize, [f64; 2])> = edges
            .iter()
            .zip(attrs)
            .map(|(&(s, d), a)| (s, d, a))
            .collect();
        all_edges.push((0, 0, [0.0, 0.0]));
        all_edges.push((1, 1, [(0.5 - 1.0) / 2.0, (1.0 + 0.2) / 2.0]));
        all_edges.push((2, 2, attrs[2]));
        let proj = |m: &[f64], v: &[f64], hh: usize, cc: usize| -> f64 {
            (0..v.len())
                .map(|k| m[(hh * c + cc) * v.len() + k] * v[k])
                .sum()
        };
        let lrelu = |v: f64| if v > 0.0 { v } else { 0.2 * v };
        let mut logits = vec![[0.0; 2]; all_edges.len()];
        for (e, (s, d, a)) in all_edges.iter().enumerate() {
            for hh in 0..heads {
                let mut z = 0.0;
                for cc in 0..c {
                    z += a_src[hh * c + cc] * proj(&w, &x[*s], hh, cc);
                    z += a_dst[hh * c + cc] * proj(&w, &x[*d], hh, cc);
                    z += a_edge[hh * c + cc] * proj(&we, a, hh, cc);
                }
                logits[e][hh] = lrelu(z);
            }
        }
        for (i, row) in out.iter().enumerate() {
            let incoming: Vec<usize> = (0..all_edges.len())
                .filter(|&e| all_edges[e].1 == i)
                .collect();
            let mut expected_out = vec![0.0; heads * c];
            for hh in 0..heads {
                let denom: f64 = incoming.iter().map(|&e| logits[e][hh].exp()).sum();
                for &e in &incoming {
                    let a = logits[e][hh].exp() / denom;
                    assert!((alpha[e][hh] - a).abs() < 1e-12, "alpha[{e}][{hh}]");
                    for cc in 0..c {
                        expected_out[hh * c + cc] += a * proj(&w, &x[all_edges[e].0], hh, cc);
                    }
                }
            }
            let expected: Vec<f64> = if concat {
                expected_out.iter().zip(&bias).map(|(o, b)| o + b).collect()
            } else {
                (0..c)
                    .map(|cc| {
                        (0..heads).map(|hh| expected_out[hh * c + cc]).sum::<f64>() / heads as f64
                            + bias[cc]
                    })
                    .collect()
            };
            for (got, want) in row.iter().zip(&expected) {
                assert!(
                    (got - want).abs() < 1e-12,
                    "concat={concat} node {i}: {got} vs {want}"
                );
            }
        }
    }
}

// (3) save → load reproduces embeddings bit for bit; metadata survives.
#[test]
fn checkpoint_round_trip_is_bit_exact() {
    let features = HashedBagOfWords::new(384);
    let mut model = GatEncoder::new(GatConfig::default(), features.id(), 42).unwrap();
    assert_eq!(
        model.parameter_count(),
        GatConfig::default().parameter_count()
    );
    let meta = TrainingMeta {
        data_hash: Some("abc".into()),
        seed: Some(42),
        epochs: Some(3),
        ..TrainingMeta::default()
    };
    model.set_training_meta(Some(meta.clone()));
    let graphs = toy_graphs();
    let before = model.embed(&graphs, &features).unwrap();
    let dir = tempfile::tempdir().unwrap();
    model.save(dir.path()).unwrap();
    let loaded = GatEncoder::load(dir.path(), features.id()).unwrap();
    let after = loaded.embed(&graphs, &features).unwrap();
    assert_eq!(before.len(), 4);
    assert_eq!(before[0].len(), 1024);
    for (a, b) in before.iter().zip(&after) {
        assert!(a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits()));
    }
    assert_eq!(loaded.training_meta(), Some(&meta));
    assert_eq!(loaded.config(), model.config());
    let norm: f32 = before[1].iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-5);
}

// (7) A checkpoint refuses features from another encoder, with a clear message.
#[test]
fn loading_with_the_wrong_encoder_fails_clearly() {
    let model = GatEncoder::new(tiny_config(), "dense-fake", 1).unwrap();
    let dir = tempfile::tempdir().unwrap();
    model.save(dir.path()).unwrap();
    let err = GatEncoder::load(dir.path(), "all-MiniLM-L6-v2").unwrap_err();
    assert!(matches!(err, GatError::EncoderMismatch { .. }), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("dense-fake") && msg.contains("all-MiniLM-L6-v2"),
        "{msg}"
    );

    // Features of the wrong id or width are refused at embedding time too.
    let graphs = toy_graphs();
    let err = model.embed(&graphs, &HashedBagOfWords::new(3)).unwrap_err();
    assert!(matches!(err, GatError::EncoderMismatch { .. }), "{err}");
    let err = model.embed(&graphs, &dense_features(5)).unwrap_err();
    assert!(matches!(err, GatError::DimMismatch { .. }), "{err}");

    // A tampered config is refused rather than silently mis-loaded.
    let path = dir.path().join("config.json");
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("\"out_dim\": 4", "\"out_dim\": 5");
    std::fs::write(&path, text).unwrap();
    assert!(GatEncoder::load(dir.path(), "dense-fake").is_err());
}

// (4) Node order within a graph (and edge order) does not change the embedding.
#[test]
fn embedding_is_invariant_to_node_and_edge_order() {
    let features = HashedBagOfWords::new(64);
    let config = GatConfig {
        in_dim: 64,
        edge_dim: 64,
        hidden: 16,
        ..GatConfig::default()
    };
    let model = GatEncoder::new(config, features.id(), 5).unwrap();
    let graphs = toy_graphs();
    let mut shuffled = graphs.clone();
    for g in &mut shuffled {
        g.nodes.reverse();
        g.edges.reverse();
        if g.nodes.len() > 2 {
            g.nodes.swap(0, 1);
        }
    }
    let a = model.embed(&graphs, &features).unwrap();
    let b = model.embed(&shuffled, &features).unwrap();
    for (x, y) in a.iter().zip(&b) {
        let diff = x
            .iter()
            .zip(y)
            .map(|(p, q)| (p - q).abs())
            .fold(0f32, f32::max);
        assert!(diff < 1e-5, "max diff {diff}");
    }
    // Batching does not change a graph's embedding either.
    let single = model.embed(&graphs[1..2], &features).unwrap();
    let diff = single[0]
        .iter()
        .zip(&a[1])
        .map(|(p, q)| (p - q).abs())
        .fold(0f32, f32::max);
    assert!(diff < 1e-5, "batched vs single {diff}");
}

#[test]
fn empty_graphs_embed_to_zero() {
    let features = dense_features(3);
    let model = GatEncoder::new(tiny_config(), "dense-fake", 2).unwrap();
    let mut graphs = toy_graphs();
    graphs.insert(1, SceneGraph::default());
    let z = model.embed(&graphs, &features).unwrap();
    assert!(z[1].iter().all(|&v| v == 0.0));
    assert!(z[0].iter().any(|&v| v != 0.0));
    let only_empty = model.embed(&[SceneGraph::default()], &features).unwrap();
    assert_eq!(only_empty, vec![vec![0.0; 4]]);
    assert!(model.embed(&[], &features).unwrap().is_empty());
}

#[test]
fn same_seed_same_model() {
    let features = dense_features(3);
    let a = GatEncoder::new(tiny_config(), "dense-fake", 9).unwrap();
    let b = GatEncoder::new(tiny_config(), "dense-fake", 9).unwrap();
    let c = GatEncoder::new(tiny_config(), "dense-fake", 10).unwrap();
    let g = toy_graphs();
    assert_eq!(
        a.embed(&g, &features).unwrap(),
        b.embed(&g, &features).unwrap()
    );
    assert_ne!(
        a.embed(&g, &features).unwrap(),
        c.embed(&g, &features).unwrap()
    );
}

/// Toy places: a random scene over a small vocabulary; the positive is a perturbed copy.
fn toy_pairs(n: usize, seed: u64) -> (Vec<SceneGraph>, Vec<SceneGraph>) {
    const LABELS: [&str; 10] = [
        "building", "tree", "sign", "lamp", "bench", "church", "fence", "window", "door", "pole",
    ];
    const ATTRS: [&str; 8] = [
        "red", "tall", "brick", "green", "old", "white", "small", "metal",
    ];
    const RELS: [&str; 4] = ["left of", "right of", "behind", "next to"];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut anchors = Vec::new();
    let mut positives = Vec::new();
    for _ in 0..n {
        let k = rng.random_range(3..6);
        let nodes: Vec<Node> = (0..k)
            .map(|i| {
                let label = LABELS[rng.random_range(0..LABELS.len())];
                let attr = ATTRS[rng.random_range(0..ATTRS.len())];
                node(&i.to_string(), label, &[attr])
            })
            .collect();
        let edges: Vec<Edge> = (1..k)
            .map(|i| {
                let j = rng.random_range(0..i);
                Edge::new(
                    i.to_string(),
                    j.to_string(),
                    RELS[rng.random_range(0..RELS.len())],
                )
            })
            .collect();
        let anchor = SceneGraph { nodes, edges };
        let mut positive = anchor.clone();
        // Perturb: drop the attribute of one node and the last edge.
        let victim = rng.random_range(0..k);
        positive.nodes[victim].attributes.clear();
        positive.edges.pop();
        anchors.push(anchor);
        positives.push(positive);
    }
    (anchors, positives)
}

// (6) A few optimiser steps reduce the loss; training is reproducible.
#[test]
fn training_reduces_loss_and_is_deterministic() {
    let features = HashedBagOfWords::new(64);
    let config = GatConfig {
        in_dim: 64,
        edge_dim: 64,
        hidden: 16,
        heads: 2,
        out_dim: 32,
        dropout: 0.1,
        ..GatConfig::default()
    };
    let (anchors, positives) = toy_pairs(16, 1);
    let run = |steps: usize| -> (f32, f32, Vec<f32>) {
        let model = GatEncoder::new(config.clone(), features.id(), 3).unwrap();
        let batch = model
            .tensors(anchors.iter().chain(&positives), &features)
            .unwrap();
        let train = TrainConfig {
            lr: 3e-3,
            total_steps: steps,
            temperature: 0.1,
            seed: 4,
            ..TrainConfig::default()
        };
        let mut trainer = Trainer::new(&model, train).unwrap();
        let before = trainer.eval_loss(&batch).unwrap();
        let losses: Vec<f32> = (0..steps)
            .map(|_| trainer.train_step(&batch).unwrap())
            .collect();
        assert_eq!(trainer.steps(), steps);
        (before, trainer.eval_loss(&batch).unwrap(), losses)
    };
    let (before, after, losses) = run(25);
    assert!(after < 0.7 * before, "loss {before} → {after} ({losses:?})");
    let (_, after2, losses2) = run(25);
    assert_eq!(losses, losses2);
    assert_eq!(after.to_bits(), after2.to_bits());
}

#[test]
fn train_pairs_checks_lengths() {
    let features = dense_features(3);
    let model = GatEncoder::new(tiny_config(), "dense-fake", 2).unwrap();
    let mut trainer = Trainer::new(&model, TrainConfig::default()).unwrap();
    let g = toy_graphs();
    assert!(trainer.train_pairs(&g[..2], &g[..1], &features).is_err());
    let loss = trainer.train_pairs(&g[..2], &g[2..], &features).unwrap();
    assert!(loss.is_finite());
}

#[test]
fn attention_is_a_distribution_over_incoming_messages() {
    let features = dense_features(3);
    let model = GatEncoder::new(tiny_config(), "dense-fake", 2).unwrap();
    let graphs = toy_graphs();
    let batch = model.tensors(&graphs, &features).unwrap();
    let (z, attention) = model.forward_with_attention(&batch).unwrap();
    assert_eq!(
        z.to_vec2::<f32>().unwrap(),
        model.forward(&batch).unwrap().to_vec2::<f32>().unwrap()
    );
    assert_eq!(attention.len(), 2);
    let n = batch.num_nodes();
    let e = batch.num_edges();
    for alpha in attention {
        let alpha = alpha.to_vec2::<f32>().unwrap();
        assert_eq!(alpha.len(), e + n);
        let mut sums = vec![[0f32; 2]; n];
        let targets = batch.edge_index.1.iter().map(|&t| t as usize).chain(0..n);
        for (row, t) in alpha.iter().zip(targets) {
            sums[t][0] += row[0];
            sums[t][1] += row[1];
        }
        assert!(
            sums.iter().flatten().all(|s| (s - 1.0).abs() < 1e-5),
            "{sums:?}"
        );
    }
}

#[test]
fn encoder_is_shareable_across_threads() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<GatEncoder>();
    assert_send_sync::<t2g::encode::gat::GatInference>();
}

#[test]
fn load_for_checks_feature_dimensions() {
    let model = GatEncoder::new(tiny_config(), "dense-fake", 1).unwrap();
    let dir = tempfile::tempdir().unwrap();
    model.save(dir.path()).unwrap();
    assert!(GatEncoder::load_for(dir.path(), &dense_features(3)).is_ok());
    let err = GatEncoder::load_for(dir.path(), &dense_features(4)).unwrap_err();
    assert!(matches!(err, GatError::DimMismatch { .. }), "{err}");
}

/// Random scene graphs over a small vocabulary: 2–20 nodes, random edges (repeated pairs, so
/// multi-edges, and nodes left without any edge), then a graph with a triple edge and an
/// isolated node, a one-node graph, a graph whose only edge is a self-loop (dropped when
/// packing) and an empty graph.
fn random_graphs(rng: &mut ChaCha8Rng, count: usize) -> Vec<SceneGraph> {
    const LABELS: [&str; 6] = ["building", "tree", "sign", "lamp", "bench", "church"];
    const RELS: [&str; 4] = ["left of", "right of", "behind", "next to"];
    let mut graphs: Vec<SceneGraph> = (0..count)
        .map(|_| {
            let n = rng.random_range(2..=20);
            let nodes = (0..n)
                .map(|i| {
                    let attrs: Vec<String> = (0..rng.random_range(0..3))
                        .map(|a| format!("attr{}", rng.random_range(0..5) + a))
                        .collect();
                    Node::new(
                        i.to_string(),
                        LABELS[rng.random_range(0..LABELS.len())],
                        attrs,
                    )
                })
                .collect();
            let edges = (0..rng.random_range(0..=2 * n))
                .filter_map(|_| {
                    // Endpoints from the first ~2/3 of the nodes, so some nodes stay isolated.
                    let s = rng.random_range(0..(2 * n / 3).max(1));
                    let t = rng.random_range(0..(2 * n / 3).max(2));
                    (s != t).then(|| {
                        Edge::new(
                            s.to_string(),
                            t.to_string(),
                            RELS[rng.random_range(0..RELS.len())],
                        )
                    })
                })
                .collect();
            SceneGraph { nodes, edges }
        })
        .collect();
    graphs.push(graph(
        vec![
            node("a", "church", &["stone"]),
            node("b", "tree", &[]),
            node("c", "fence", &[]),
        ],
        &[
            ("a", "b", "left of"),
            ("a", "b", "left of"),
            ("a", "b", "next to"),
        ],
    ));
    graphs.push(graph(vec![node("x", "bench", &["wooden"])], &[]));
    graphs.push(graph(vec![node("y", "tower", &[])], &[("y", "y", "above")]));
    graphs.push(SceneGraph::default());
    graphs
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

/// Random (non-zero) biases, so that the inference path's bias handling is exercised.
fn randomise_biases(model: &GatEncoder, rng: &mut ChaCha8Rng) {
    for (name, var) in model.named_vars() {
        if name.ends_with("bias") {
            let v: Vec<f64> = (0..var.elem_count())
                .map(|_| rng.random_range(-0.5..0.5))
                .collect();
            let t = Tensor::from_vec(v, var.dims(), &Device::Cpu)
                .unwrap()
                .to_dtype(var.dtype())
                .unwrap();
            var.set(&t).unwrap();
        }
    }
}

// (8) The inference path equals the training forward on random graphs, for every layer count,
// head mode and edge direction, batched and one graph at a time.
#[test]
fn inference_path_matches_the_training_forward() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let features = dense_features(12);
    let mut worst = 0f32;
    for layers in 1..=3 {
        for concat_last in [false, true] {
            for bidirectional in [true, false] {
                let config = GatConfig {
                    in_dim: 12,
                    edge_dim: 12,
                    hidden: 5,
                    heads: 3,
                    layers,
                    concat_last,
                    out_dim: 7,
                    bidirectional,
                    ..GatConfig::default()
                };
                let what =
                    format!("layers={layers} concat_last={concat_last} bidir={bidirectional}");
                let model = GatEncoder::new(config, "dense-fake", layers as u64).unwrap();
                randomise_biases(&model, &mut rng);
                let fast = model.inference().unwrap();
                let graphs = random_graphs(&mut rng, 6);
                let batch = model.tensors(&graphs, &features).unwrap();
                let reference = model.forward(&batch).unwrap().to_vec2::<f32>().unwrap();
                let batched = fast.forward(&batch).unwrap();
                let diff = max_abs_diff(&reference, &batched);
                assert!(diff <= 1e-5, "{what}: max abs diff {diff:e}");
                worst = worst.max(diff);
                assert!(batched.last().unwrap().iter().all(|&v| v == 0.0), "{what}");
                for (g, want) in graphs.iter().zip(&reference) {
                    let alone = fast.embed(std::slice::from_ref(g), &features).unwrap();
                    let diff = max_abs_diff(&alone, std::slice::from_ref(want));
                    assert!(
                        diff <= 1e-5,
                        "{what}: one graph alone, max abs diff {diff:e}"
                    );
                }
            }
        }
    }
    println!("inference vs training forward: max abs diff {worst:e}");
}

// (8b) First-layer rows kept by phrase give the same embeddings bit for bit: from a cold
// cache, a warm one, a cache too small to hold a batch, and one graph at a time; and a graph
// embeds to the same bits alone as in a batch.
#[test]
fn first_layer_cache_keeps_embeddings_bit_for_bit() {
    let mut rng = ChaCha8Rng::seed_from_u64(33);
    let features = dense_features(384);
    let model = GatEncoder::new(GatConfig::default(), "dense-fake", 8).unwrap();
    randomise_biases(&model, &mut rng);
    let fast = model.inference().unwrap();
    let graphs = random_graphs(&mut rng, 12);
    let bits = |e: &[Vec<f32>]| -> Vec<Vec<u32>> {
        e.iter()
            .map(|v| v.iter().map(|x| x.to_bits()).collect())
            .collect()
    };
    let want = bits(&fast.embed(&graphs, &features).unwrap());
    let cache = FirstLayerCache::new(10_000);
    for round in 0..2 {
        let got = fast.embed_cached(&graphs, &features, &cache).unwrap();
        assert!(bits(&got) == want, "batched, round {round}");
    }
    let stats = cache.stats();
    assert!(stats.len > 0 && stats.hits > 0, "{stats:?}");
    // Every product of the inference path is row by row (the packed kernels, AVX2 or
    // portable alike), so a graph embeds to the same bits alone as in a batch on any CPU.
    let tiny = FirstLayerCache::new(3);
    for (i, g) in graphs.iter().enumerate() {
        let alone = bits(&fast.embed(std::slice::from_ref(g), &features).unwrap());
        assert!(alone[0] == want[i], "graph {i}: alone and batched differ");
        for cache in [&cache, &tiny] {
            let got = fast
                .embed_cached(std::slice::from_ref(g), &features, cache)
                .unwrap();
            assert!(bits(&got) == alone, "graph {i} alone");
        }
    }
    let off = FirstLayerCache::new(0);
    assert!(bits(&fast.embed_cached(&graphs, &features, &off).unwrap()) == want);
    assert_eq!(off.stats().len, 0);
}

// (9) The same at the default (shipped) size, and for an f64 model computed in f32.
#[test]
fn inference_path_matches_at_default_size_and_from_f64() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let features = dense_features(384);
    let model = GatEncoder::new(GatConfig::default(), "dense-fake", 3).unwrap();
    randomise_biases(&model, &mut rng);
    let graphs = random_graphs(&mut rng, 4);
    let reference = model.embed(&graphs, &features).unwrap();
    let fast = model
        .inference()
        .unwrap()
        .embed(&graphs, &features)
        .unwrap();
    let diff = max_abs_diff(&reference, &fast);
    assert!(diff <= 1e-5, "default size: max abs diff {diff:e}");

    let small =
        GatEncoder::new_with(tiny_config(), "dense-fake", 4, DType::F64, &Device::Cpu).unwrap();
    let features = dense_features(3);
    let graphs = random_graphs(&mut rng, 3);
    let reference: Vec<Vec<f32>> = small.embed(&graphs, &features).unwrap();
    let fast = small
        .inference()
        .unwrap()
        .embed(&graphs, &features)
        .unwrap();
    let diff = max_abs_diff(&reference, &fast);
    assert!(diff <= 1e-5, "f64 model: max abs diff {diff:e}");
}

#[test]
fn inference_path_checks_its_inputs() {
    let model = GatEncoder::new(tiny_config(), "dense-fake", 1).unwrap();
    let fast = model.inference().unwrap();
    assert_eq!(fast.encoder_id(), "dense-fake");
    assert_eq!(fast.config(), model.config());
    let graphs = toy_graphs();
    let err = fast.embed(&graphs, &HashedBagOfWords::new(3)).unwrap_err();
    assert!(matches!(err, GatError::EncoderMismatch { .. }), "{err}");
    let err = fast.embed(&graphs, &dense_features(5)).unwrap_err();
    assert!(matches!(err, GatError::DimMismatch { .. }), "{err}");
    assert!(fast.embed(&[], &dense_features(3)).unwrap().is_empty());
    // A hand-built batch with an out-of-range edge is refused, not indexed.
    let mut batch = model.tensors(&graphs, &dense_features(3)).unwrap();
    batch.edge_index.0[0] = 999;
    assert!(matches!(
        fast.forward(&batch),
        Err(GatError::InvalidInput(_))
    ));
}
