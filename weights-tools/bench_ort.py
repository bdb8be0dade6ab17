"""The ONNX Runtime peer for `pairloc bench`: torchvision's resnet34 up to
global average pooling, exported to ONNX and run by ONNX Runtime's CPU
provider on the same machine, same threads, same input size. Run it in
the same minute as `pairloc bench` and compare the ratio, not absolute
times (shared machines drift between runs).

    pip install onnxruntime onnx
    python weights-tools/bench_ort.py [--threads 2] [--size 224] [--batch 1] [--iters 20]
"""
import os
import tempfile

import numpy as np
import onnxruntime as ort
import torch
import torchvision

from peer_bench import arguments, report, time_forwards


def export(path, size, batch):
    model = torchvision.models.resnet34(weights=None)
    model.fc = torch.nn.Identity()
    model.eval()
    x = torch.randn(batch, 3, size, size)
    # The TorchScript exporter: no onnxscript needed.
    torch.onnx.export(model, x, path, input_names=["x"], output_names=["descriptor"], opset_version=17, dynamo=False)


def main():
    args = arguments()
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "resnet34.onnx")
        export(path, args.size, args.batch)
        options = ort.SessionOptions()
        options.intra_op_num_threads = args.threads
        options.inter_op_num_threads = 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        session = ort.InferenceSession(path, options, providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).standard_normal((args.batch, 3, args.size, args.size), dtype=np.float32)
    ms = time_forwards(lambda: session.run(None, {"x": x}), args)
    report(f"onnxruntime {ort.__version__} CPU, {args.threads} threads, batch {args.batch}, {args.size}x{args.size}", ms)


if __name__ == "__main__":
    main()
