#!/usr/bin/env python3
"""Dynamic int8 quantisation of the fp32 phrase encoder: the served model, model-dq8.onnx.

The weight matmuls become `MatMulInteger` on int8 weights, quantised once per output channel
(per_channel), with activations quantised per call: ONNX Runtime then runs them as integer dot
products (VNNI where present, AVX2 `vpmaddubsw` otherwise) instead of fp32 FMAs.

Weights use 7 bits (`reduce_range`). On CPUs without VNNI the AVX2 kernel adds pairs of
u8 x s8 products in saturating 16-bit lanes; with 8-bit weights such a pair can overflow
(255 * 127 * 2 > 32767), with 7-bit weights it cannot (255 * 64 * 2 < 32767). The integer
sums are then exact on every CPU, so an AVX-512 VNNI Xeon and an AVX2 EPYC give the same
vectors up to the float rounding after them.

    quantize_onnx.py FP32.onnx OUT.onnx [--verify]

--verify runs both models on random token batches and fails unless the mean-pooled,
normalised vectors agree at cosine >= 0.95 each (the retrieval-quality check is
tests/phrase_encoder.rs and `t2g eval`, not this).

Needs `onnx`, `numpy` and `onnxruntime`; set-up time only (scripts/setup-models.sh).
"""

import argparse
import sys

import numpy as np
from onnxruntime.quantization import QuantType, quantize_dynamic


def pooled(session, ids, mask):
    feeds = {"input_ids": ids, "attention_mask": mask}
    if "token_type_ids" in [i.name for i in session.get_inputs()]:
        feeds["token_type_ids"] = np.zeros_like(ids)
    hidden = session.run(None, feeds)[0]
    v = (hidden * mask[:, :, None]).sum(1) / mask.sum(1, keepdims=True)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def verify(reference, quantized):
    import onnxruntime as ort

    rng = np.random.default_rng(0)
    a, b = (ort.InferenceSession(p, providers=["CPUExecutionProvider"]) for p in (reference, quantized))
    worst = 1.0
    for _ in range(4):
        ids = rng.integers(1000, 30000, size=(8, 12), dtype=np.int64)
        ids[:, 0], ids[:, -1] = 101, 102
        mask = np.ones_like(ids)
        mask[::2, 8:] = 0
        worst = min(worst, float((pooled(a, ids, mask) * pooled(b, ids, mask)).sum(1).min()))
    print(f"quantize_onnx: worst cosine to the fp32 model on random tokens: {worst:.4f}")
    return worst >= 0.95


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fp32")
    parser.add_argument("out")
    parser.add_argument("--verify", action="store_true")
    args = parser.parse_args()
    quantize_dynamic(
        args.fp32,
        args.out,
        weight_type=QuantType.QInt8,
        per_channel=True,
        reduce_range=True,
    )
    if args.verify and not verify(args.fp32, args.out):
        sys.exit("quantize_onnx: the quantised model is too far from the fp32 model")


if __name__ == "__main__":
    main()
