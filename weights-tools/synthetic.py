"""Deterministic stand-in weights for torchvision ResNets.

The Rust twin is src/nn/synthetic.rs: both must give the same bits. Each tensor
has its own splitmix64 stream seeded with seed ^ fnv1a64(name); a value is
u * scale + offset in float32, u = (next >> 40) * 2**-23 - 1 (exact in f32),
scale and offset rounded from float64 to float32. C order of PyTorch's shape.
"""
import math

import numpy as np

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
MASK = (1 << 64) - 1


def fnv1a64(data: bytes) -> int:
    h = 0xCBF29CE484222325
    for b in data:
        h = ((h ^ b) * 0x100000001B3) & MASK
    return h


def splitmix64(state: int, count: int) -> np.ndarray:
    """The first `count` outputs of splitmix64 started at `state`."""
    with np.errstate(over="ignore"):
        z = np.uint64(state) + np.arange(1, count + 1, dtype=np.uint64) * GOLDEN
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def tensor_values(seed: int, name: str, shape, scale: float, offset: float) -> np.ndarray:
    count = int(np.prod(shape))
    bits = splitmix64(seed ^ fnv1a64(name.encode()), count)
    u = (bits >> np.uint64(40)).astype(np.float32) * np.float32(2.0**-23) - np.float32(1.0)
    return (u * np.float32(scale) + np.float32(offset)).astype(np.float32).reshape(shape)


BLOCKS = {"resnet18": [2, 2, 2, 2], "resnet34": [3, 4, 6, 3]}


def resnet_state_dict(arch: str, seed: int) -> dict:
    """A torchvision-named state dict (no fc) as numpy float32 arrays."""
    sd = {}

    def conv(name, out_c, in_c, k):
        key = f"{name}.weight"
        sd[key] = tensor_values(seed, key, (out_c, in_c, k, k), math.sqrt(6.0 / (in_c * k * k)), 0.0)

    def bn(name, c, damped):
        gamma = (0.1, 0.3) if damped else (0.25, 1.0)
        for field, (scale, offset) in [("weight", gamma), ("bias", (0.1, 0.0)),
                                       ("running_mean", (0.1, 0.0)), ("running_var", (0.25, 1.0))]:
            key = f"{name}.{field}"
            sd[key] = tensor_values(seed, key, (c,), scale, offset)

    conv("conv1", 64, 3, 7)
    bn("bn1", 64, False)
    in_c = 64
    for stage, count in enumerate(BLOCKS[arch]):
        width = 64 << stage
        for b in range(count):
            p = f"layer{stage + 1}.{b}"
            block_in = in_c if b == 0 else width
            conv(f"{p}.conv1", width, block_in, 3)
            bn(f"{p}.bn1", width, False)
            conv(f"{p}.conv2", width, width, 3)
            bn(f"{p}.bn2", width, True)
            if b == 0 and stage > 0:
                conv(f"{p}.downsample.0", width, block_in, 1)
                bn(f"{p}.downsample.1", width, False)
        in_c = width
    return sd
