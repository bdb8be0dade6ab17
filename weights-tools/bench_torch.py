"""The peer for `pairloc bench`: torchvision's resnet34 up to global
average pooling, on the same machine, same threads, same input size; on
the CPU, or with --device cuda on an NVIDIA GPU (fp32, cudnn autotuned;
each timed call ends with a device synchronise).

    python weights-tools/bench_torch.py [--threads 2] [--size 224] [--batch 1] [--iters 20] [--device cpu|cuda]
"""
import torch
import torchvision

from peer_bench import arguments, report, time_forwards


def main():
    args = arguments(extra=lambda ap: ap.add_argument("--device", choices=["cpu", "cuda"], default="cpu"))
    torch.set_num_threads(args.threads)
    model = torchvision.models.resnet34(weights=None)
    model.fc = torch.nn.Identity()
    model = model.eval().to(memory_format=torch.channels_last)
    x = torch.randn(args.batch, 3, args.size, args.size).to(memory_format=torch.channels_last)
    if args.device == "cuda":
        torch.backends.cudnn.benchmark = True
        model, x = model.cuda(), x.cuda()

        def forward():
            model(x)
            torch.cuda.synchronize()

        where = f"CUDA ({torch.cuda.get_device_name()})"
    else:
        forward = lambda: model(x)  # noqa: E731
        where = f"CPU, {args.threads} threads"
    with torch.inference_mode():
        ms = time_forwards(forward, args)
    report(f"torch {torch.__version__} {where}, channels-last, batch {args.batch}, {args.size}x{args.size}", ms)


if __name__ == "__main__":
    main()
