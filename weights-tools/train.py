"""Trains the Siamese relative-pose network (Laskar et al. 2017) and exports
it as one safetensors file that pairloc loads (backbone keys as torchvision,
head keys head.fc_i / head.bn_i / head.fc_t / head.fc_r).

    python weights-tools/train.py --dataset building/ --out model.safetensors \
        [--arch resnet34] [--imagenet resnet34-b627a593.pth] [--epochs 200] ...

Defaults follow the paper: SGD, lr 0.1 divided by 10 every 50 epochs, 200
epochs, batch 64, weight decay 1e-5, loss |dt_gt - dt| + beta |dq_gt - dq|
(beta 1), 50 % swap augmentation (swap the pair, conjugate dq, negate dt),
random 224 crop of the 256-resized image and colour jitter 0.4.
"""
import argparse
import os
import random
import statistics
import time

import numpy as np
import torch
import torchvision
from PIL import Image
from safetensors.torch import save_file
from torchvision import transforms

from pairs import build_pairs, conjugate, read_dataset, relative

NORMALIZE = transforms.Normalize(mean=[0.485, 0.456, 0.406], std=[0.229, 0.224, 0.225])


class RelPoseNet(torch.nn.Module):
    """Siamese backbone (shared weights, truncated after average pooling) and
    the regression head on concat(db, query)."""

    def __init__(self, arch="resnet34", hidden=1024, head_bn=True, dropout=0.0):
        super().__init__()
        self.backbone = getattr(torchvision.models, arch)(weights=None)
        self.backbone.fc = torch.nn.Identity()
        self.fc_i = torch.nn.Linear(1024, hidden)
        self.bn_i = torch.nn.BatchNorm1d(hidden) if head_bn else None
        self.dropout = torch.nn.Dropout(dropout) if dropout > 0 else None
        self.fc_t = torch.nn.Linear(hidden, 3)
        self.fc_r = torch.nn.Linear(hidden, 4)

    def head(self, pair_features):
        h = self.fc_i(pair_features)
        if self.bn_i is not None:
            h = self.bn_i(h)
        h = torch.relu(h)
        if self.dropout is not None:
            h = self.dropout(h)
        return self.fc_t(h), self.fc_r(h)

    def forward(self, db, query):
        features = self.backbone(torch.cat([db, query]))
        f_db, f_q = features.chunk(2)
        return self.head(torch.cat([f_db, f_q], dim=1))


def paper_loss(t, q, t_gt, q_gt, beta=1.0):
    """|dt_gt - dt|_2 + beta |dq_gt - dq|_2, averaged over the batch (q not normalised)."""
    return (torch.linalg.norm(t_gt - t, dim=1) + beta * torch.linalg.norm(q_gt - q, dim=1)).mean()


def swap(dq, dt):
    """Labels of the swapped pair (query <-> db)."""
    return conjugate(dq), -dt


class Pairs(torch.utils.data.Dataset):
    def __init__(self, items, pairs, tf, swap_prob):
        self.items, self.pairs, self.tf, self.swap_prob = items, pairs, tf, swap_prob

    def __len__(self):
        return len(self.pairs)

    def __getitem__(self, k):
        i, j = self.pairs[k]
        if random.random() < self.swap_prob:
            i, j = j, i  # the swapped pair's labels follow from its own poses: conj(dq), -dt
        dq, dt = relative(self.items[i][2], self.items[j][2])
        load = lambda idx: self.tf(Image.open(self.items[idx][0]).convert("RGB"))
        return load(i), load(j), torch.tensor(dt, dtype=torch.float32), torch.tensor(dq, dtype=torch.float32)


def export(model, path, dtype=torch.float16, resize=256, crop=224):
    tensors = {k: v for k, v in model.backbone.state_dict().items() if not k.endswith("num_batches_tracked") and not k.startswith("fc.")}
    for name in ["fc_i", "bn_i", "fc_t", "fc_r"]:
        module = getattr(model, name)
        if module is None:
            continue
        for k, v in module.state_dict().items():
            if not k.endswith("num_batches_tracked"):
                tensors[f"head.{name}.{k}"] = v
    tensors = {k: v.detach().to(dtype).contiguous() for k, v in tensors.items()}
    # pairloc reads the preprocessing the model was trained with from here.
    metadata = {"format": "pairloc", "pairloc.resize": str(resize), "pairloc.crop": str(crop)}
    save_file(tensors, path, metadata=metadata)


def evaluate(model, loader, device):
    model.eval()
    t_err, r_err = [], []
    with torch.no_grad():
        for db, q, dt, dq in loader:
            t, r = model(db.to(device), q.to(device))
            t, r = t.cpu(), r.cpu()
            t = torch.nn.functional.normalize(t, dim=1)
            r = torch.nn.functional.normalize(r, dim=1)
            cos_t = (t * torch.nn.functional.normalize(dt, dim=1)).sum(1).clamp(-1, 1)
            cos_r = (r * dq).sum(1).abs().clamp(-1, 1)
            t_err += torch.rad2deg(torch.acos(cos_t)).tolist()
            r_err += torch.rad2deg(2 * torch.acos(cos_r)).tolist()
    model.train()
    return statistics.median(t_err), statistics.median(r_err)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", required=True, help="7-Scenes layout root")
    ap.add_argument("--out", required=True)
    ap.add_argument("--arch", default="resnet34", choices=["resnet34", "resnet18"])
    ap.add_argument("--imagenet", help="torchvision ImageNet checkpoint for the backbone (else from scratch)")
    ap.add_argument("--epochs", type=int, default=200)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--optimizer", default="sgd", choices=["sgd", "adam"])
    ap.add_argument("--lr", type=float, default=0.1)
    ap.add_argument("--lr-step", type=int, default=50)
    ap.add_argument("--lr-gamma", type=float, default=0.1)
    ap.add_argument("--momentum", type=float, default=0.9)
    ap.add_argument("--weight-decay", type=float, default=1e-5)
    ap.add_argument("--beta", type=float, default=1.0)
    ap.add_argument("--hidden", type=int, default=1024)
    ap.add_argument("--no-head-bn", action="store_true")
    ap.add_argument("--dropout", type=float, default=0.0)
    ap.add_argument("--resize", type=int, default=256)
    ap.add_argument("--crop", type=int, default=224)
    ap.add_argument("--jitter", type=float, default=0.4)
    ap.add_argument("--swap", type=float, default=0.5, help="probability of the swap augmentation")
    ap.add_argument("--exclude-scene", action="append", default=[], help="leave a scene out of training")
    ap.add_argument("--checkpoint", help="checkpoint file, written every epoch and resumed from")
    ap.add_argument("--max-minutes", type=float, default=0, help="stop (and export) after this long")
    ap.add_argument("--device", default="auto", help="cpu, cuda, or auto (cuda when available)")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dtype", default="f16", choices=["f16", "f32"])
    args = ap.parse_args()
    torch.manual_seed(args.seed)
    random.seed(args.seed)
    if args.threads:
        torch.set_num_threads(args.threads)
    train_items = read_dataset(args.dataset, "train", args.exclude_scene)
    val_items = read_dataset(args.dataset, "test", args.exclude_scene)
    train_tf = transforms.Compose([transforms.Resize(args.resize), transforms.RandomCrop(args.crop),
                                   transforms.ColorJitter(args.jitter, args.jitter, args.jitter), transforms.ToTensor(), NORMALIZE])
    val_tf = transforms.Compose([transforms.Resize(args.resize), transforms.CenterCrop(args.crop), transforms.ToTensor(), NORMALIZE])
    val = Pairs(val_items, build_pairs(val_items, seed=1), val_tf, 0.0)
    val_loader = torch.utils.data.DataLoader(val, batch_size=args.batch, num_workers=args.workers)
    model = RelPoseNet(args.arch, args.hidden, not args.no_head_bn, args.dropout)
    if args.imagenet:
        state = torch.load(args.imagenet, map_location="cpu", weights_only=True)
        model.backbone.load_state_dict({k: v for k, v in state.items() if not k.startswith("fc.")}, strict=False)
    device = torch.device("cuda" if args.device == "auto" and torch.cuda.is_available() else ("cpu" if args.device == "auto" else args.device))
    model = model.to(device, memory_format=torch.channels_last)
    if args.optimizer == "sgd":
        opt = torch.optim.SGD(model.parameters(), lr=args.lr, momentum=args.momentum, weight_decay=args.weight_decay)
    else:
        opt = torch.optim.Adam(model.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    sched = torch.optim.lr_scheduler.StepLR(opt, args.lr_step, args.lr_gamma)
    start_epoch = 0
    if args.checkpoint and os.path.exists(args.checkpoint):
        ck = torch.load(args.checkpoint, map_location=device, weights_only=False)
        model.load_state_dict(ck["model"]); opt.load_state_dict(ck["opt"]); sched.load_state_dict(ck["sched"])
        start_epoch = ck["epoch"] + 1
        print(f"resumed from {args.checkpoint} at epoch {start_epoch}")
    started = time.time()
    print(f"{len(train_items)} training images, {len(val_items)} validation images, {args.arch} at {args.crop}")
    for epoch in range(start_epoch, args.epochs):
        pairs = build_pairs(train_items, seed=args.seed + epoch)  # a fresh partner per image each epoch
        loader = torch.utils.data.DataLoader(Pairs(train_items, pairs, train_tf, args.swap), batch_size=args.batch,
                                             shuffle=True, num_workers=args.workers, drop_last=len(pairs) > args.batch)
        losses = []
        for db, q, dt, dq in loader:
            to = lambda x: x.to(device, memory_format=torch.channels_last, non_blocking=True)
            t, r = model(to(db), to(q))
            loss = paper_loss(t, r, dt.to(device), dq.to(device), args.beta)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
        sched.step()
        t_med, r_med = evaluate(model, val_loader, device) if len(val) else (float("nan"), float("nan"))
        minutes = (time.time() - started) / 60
        print(f"epoch {epoch + 1}: loss {statistics.mean(losses):.4f}, validation median direction error {t_med:.1f} deg, "
              f"rotation error {r_med:.1f} deg, {minutes:.1f} min", flush=True)
        if args.checkpoint:
            torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(), "epoch": epoch}, args.checkpoint)
        if args.max_minutes and minutes > args.max_minutes:
            print("time budget reached")
            break
    model.eval().cpu()
    export(model, args.out, torch.float16 if args.dtype == "f16" else torch.float32, args.resize, args.crop)
    print(f"exported {args.out}")


if __name__ == "__main__":
    main()
