"""The CPU peer for `pairloc bench`: torchvision's resnet34 up to global
average pooling, on the same machine, same threads, same input size.

    python weights-tools/bench_torch.py [--threads 2] [--size 224] [--batch 1] [--iters 20]
"""
import torch
import torchvision

from peer_bench import arguments, report, time_forwards


def main():
    args = arguments()
    torch.set_num_threads(args.threads)
    model = torchvision.models.resnet34(weights=None)
    model.fc = torch.nn.Identity()
    model = model.eval().to(memory_format=torch.channels_last)
    x = torch.randn(args.batch, 3, args.size, args.size).to(memory_format=torch.channels_last)
    with torch.inference_mode():
        ms = time_forwards(lambda: model(x), args)
    report(f"torch {torch.__version__} CPU, {args.threads} threads, channels-last, batch {args.batch}, {args.size}x{args.size}", ms)


if __name__ == "__main__":
    main()
