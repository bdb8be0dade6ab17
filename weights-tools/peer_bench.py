"""What the CPU peers of `pairloc bench` share (bench_torch.py,
bench_ort.py): the same arguments, the same timing (median of `iters`
after `warmup`, ms per image) and the same report lines."""
import argparse
import statistics
import time


def arguments(extra=None):
    """The shared arguments; `extra(parser)` adds a peer's own."""
    ap = argparse.ArgumentParser()
    if extra is not None:
        extra(ap)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    return ap.parse_args()


def time_forwards(forward, args):
    """ms per image of each timed call of `forward()`, after the warm-up."""
    for _ in range(args.warmup):
        forward()
    ms = []
    for _ in range(args.iters):
        t = time.perf_counter()
        forward()
        ms.append((time.perf_counter() - t) * 1e3 / args.batch)
    return ms


def report(label, ms):
    median = statistics.median(ms)
    print(label)
    print(f"ms per image: median {median:.2f}, min {min(ms):.2f}, max {max(ms):.2f}; images/s {1e3 / median:.2f}")
