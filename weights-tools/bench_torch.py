"""The CPU peer for `pairloc bench`: torchvision's resnet34 up to global
average pooling, on the same machine, same threads, same input size.

    python weights-tools/bench_torch.py [--threads 2] [--size 224] [--batch 1] [--iters 20]
"""
import argparse
import statistics
import time

import torch
import torchvision


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model = torchvision.models.resnet34(weights=None)
    model.fc = torch.nn.Identity()
    model = model.eval().to(memory_format=torch.channels_last)
    x = torch.randn(args.batch, 3, args.size, args.size).to(memory_format=torch.channels_last)
    with torch.inference_mode():
        for _ in range(args.warmup):
            model(x)
        ms = []
        for _ in range(args.iters):
            t = time.perf_counter()
            model(x)
            ms.append((time.perf_counter() - t) * 1e3 / args.batch)
    median = statistics.median(ms)
    print(f"torch {torch.__version__} CPU, {args.threads} threads, channels-last, batch {args.batch}, {args.size}x{args.size}")
    print(f"ms per image: median {median:.2f}, min {min(ms):.2f}, max {max(ms):.2f}; images/s {1e3 / median:.2f}")


if __name__ == "__main__":
    main()
