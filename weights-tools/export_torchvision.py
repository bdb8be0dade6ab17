"""Exports a torchvision ResNet (resnet34 or resnet18) state dict to safetensors
with torchvision's key names, as pairloc loads it.

    # ImageNet weights, from a checkpoint torchvision downloaded earlier
    # (e.g. ~/.cache/torch/hub/checkpoints/resnet34-b627a593.pth):
    python weights-tools/export_torchvision.py --arch resnet34 \
        --checkpoint resnet34-b627a593.pth --out weights/resnet34.safetensors
    # or let torchvision download them (needs network access):
    python weights-tools/export_torchvision.py --arch resnet34 --imagenet --out ...
    # random initialisation (torchvision's own init, seeded):
    python weights-tools/export_torchvision.py --arch resnet34 --seed 0 --out ...

`fc.*` is kept (pairloc ignores it); `num_batches_tracked` is dropped.
"""
import argparse
import os

import torch
import torchvision
from safetensors.torch import save_file

DTYPES = {"f32": torch.float32, "f16": torch.float16, "bf16": torch.bfloat16}


def build(arch: str, checkpoint: str | None, imagenet: bool, seed: int) -> dict:
    if checkpoint:
        model = getattr(torchvision.models, arch)(weights=None)
        state = torch.load(checkpoint, map_location="cpu", weights_only=True)
        model.load_state_dict(state.get("state_dict", state))
    elif imagenet:
        model = getattr(torchvision.models, arch)(weights="IMAGENET1K_V1")
    else:
        torch.manual_seed(seed)
        model = getattr(torchvision.models, arch)(weights=None)
    return model.state_dict()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arch", choices=["resnet34", "resnet18"], default="resnet34")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--checkpoint", help="a torchvision .pth state dict")
    src.add_argument("--imagenet", action="store_true", help="torchvision's IMAGENET1K_V1 (downloads)")
    ap.add_argument("--seed", type=int, default=0, help="seed for random initialisation")
    ap.add_argument("--dtype", choices=sorted(DTYPES), default="f32")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    state = build(args.arch, args.checkpoint, args.imagenet, args.seed)
    tensors = {k: v.detach().to(DTYPES[args.dtype]).contiguous() for k, v in state.items() if not k.endswith("num_batches_tracked")}
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    save_file(tensors, args.out, metadata={"arch": args.arch, "source": "torchvision"})
    size = sum(t.numel() * t.element_size() for t in tensors.values())
    print(f"wrote {len(tensors)} tensors ({size / 2**20:.1f} MiB, {args.dtype}) to {args.out}")


if __name__ == "__main__":
    main()
