"""Builds the parity fixtures in tests/fixtures/ with torchvision.

Weights come from synthetic.py (regenerated bit for bit in Rust), so only
small files are committed: the preprocessed input tensors and the
descriptors torchvision computes from them.

    python weights-tools/make_fixtures.py [--out tests/fixtures]

Written (all little-endian float32 .npy):
  inputs.npy          [3, 3, 224, 224]  torchvision's preprocessing of images/*
  resnet34_seed7.npy  [3, 512]          resnet34 (synthetic, seed 7) on inputs
  resnet18_seed7.npy  [3, 512]          resnet18 (synthetic, seed 7) on inputs
  input_rect.npy      [1, 3, 136, 204]  chelsea.png, Resize(136), no crop
  resnet34_seed7_rect.npy [1, 512]
  inputs_64.npy       [3, 3, 64, 64]    images/*, Resize(72), CenterCrop(64) (the bundled model's)
  resnet18_seed7_64.npy [3, 512]        resnet18 on inputs_64: small layers, the direct form's turn
"""
import argparse
import os

import numpy as np
import torch
import torchvision
from PIL import Image
from torchvision import transforms

from synthetic import resnet_state_dict

IMAGES = ["chelsea.png", "coffee.png", "rocket.jpg"]
SEED = 7
NORMALIZE = transforms.Normalize(mean=[0.485, 0.456, 0.406], std=[0.229, 0.224, 0.225])


def backbone(arch: str, seed: int) -> torch.nn.Module:
    model = getattr(torchvision.models, arch)(weights=None)
    sd = {k: torch.from_numpy(v) for k, v in resnet_state_dict(arch, seed).items()}
    missing, unexpected = model.load_state_dict(sd, strict=False)
    assert not unexpected, unexpected
    assert all(k.startswith("fc.") or k.endswith("num_batches_tracked") for k in missing), missing
    model.fc = torch.nn.Identity()  # truncated after global average pooling
    return model.eval()


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(here, "..", "tests", "fixtures"))
    args = ap.parse_args()
    torch.set_num_threads(2)
    images = [Image.open(os.path.join(args.out, "images", f)).convert("RGB") for f in IMAGES]
    eval_tf = transforms.Compose([transforms.Resize(256), transforms.CenterCrop(224), transforms.ToTensor(), NORMALIZE])
    inputs = torch.stack([eval_tf(im) for im in images])
    rect_tf = transforms.Compose([transforms.Resize(136), transforms.ToTensor(), NORMALIZE])
    rect = rect_tf(images[0]).unsqueeze(0)
    small_tf = transforms.Compose([transforms.Resize(72), transforms.CenterCrop(64), transforms.ToTensor(), NORMALIZE])
    small = torch.stack([small_tf(im) for im in images])
    out = {"inputs.npy": inputs, "input_rect.npy": rect, "inputs_64.npy": small}
    with torch.no_grad():
        for arch in ["resnet34", "resnet18"]:
            out[f"{arch}_seed{SEED}.npy"] = backbone(arch, SEED)(inputs)
        out[f"resnet34_seed{SEED}_rect.npy"] = backbone("resnet34", SEED)(rect)
        out[f"resnet18_seed{SEED}_64.npy"] = backbone("resnet18", SEED)(small)
    for name, t in out.items():
        arr = np.ascontiguousarray(t.numpy().astype("<f4"))
        np.save(os.path.join(args.out, name), arr)
        print(f"{name}: {arr.shape}, max |x| {np.abs(arr).max():.4g}")


if __name__ == "__main__":
    main()
