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

    def forward(self, db, query, with_features=False):
        features = self.backbone(torch.cat([db, query]))
        f_db, f_q = features.chunk(2)
        t, r = self.head(torch.cat([f_db, f_q], dim=1))
        return (t, r, f_db, f_q) if with_features else (t, r)


def paper_loss(t, q, t_gt, q_gt, beta=1.0):
    """|dt_gt - dt|_2 + beta |dq_gt - dq|_2, averaged over the batch (q not normalised)."""
    return (torch.linalg.norm(t_gt - t, dim=1) + beta * torch.linalg.norm(q_gt - q, dim=1)).mean()


def retrieval_loss(f_db, f_q, temperature=0.1):
    """Auxiliary loss (not in the paper): InfoNCE over the batch's cosine
    similarities, each pair's two images (overlapping views of one place,
    usually under different lighting) the positives, every other image of the
    batch a negative, both directions. The paper's loss alone does not make
    the descriptors retrieve: trained from scratch they matched images by a
    sequence's lighting, not by place (see the README's model card)."""
    a = torch.nn.functional.normalize(f_db, dim=1)
    b = torch.nn.functional.normalize(f_q, dim=1)
    logits = a @ b.T / temperature
    target = torch.arange(len(a), device=a.device)
    return (torch.nn.functional.cross_entropy(logits, target) + torch.nn.functional.cross_entropy(logits.T, target)) / 2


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


def centre_offset(size, crop):
    """Where a centre crop starts, as torchvision's CenterCrop (and pairloc)
    place it: round((size - crop) / 2) with Python's round, half to even, so
    that a difference of 3 mod 4 rounds up where floor would not."""
    return int(round((size - crop) / 2.0))


class Preloaded:
    """The whole training set decoded once and resized (Pillow, as pairloc
    resizes) into one uint8 tensor; random crops and colour jitter then run on
    batches of tensors. Decoding a PNG per sample costs more than a small
    network's training step on a CPU, so this is what makes low-resolution
    CPU training fast. Memory: images x 3 x resize x (resize * aspect) bytes."""

    def __init__(self, items, resize):
        resize_tf = transforms.Resize(resize)
        frames = [torch.from_numpy(np.array(resize_tf(Image.open(path).convert("RGB")))).permute(2, 0, 1) for path, _, _ in items]
        shapes = {tuple(f.shape) for f in frames}
        if len(shapes) != 1:
            raise SystemExit(f"--preload needs images of one size, found {sorted(shapes)}")
        self.images = torch.stack(frames)
        self.items = items

    def crops(self, indices, crop, random_offsets, jitter):
        """Float, normalised crops of the given images (random or centre)."""
        _, _, h, w = self.images.shape
        out = torch.empty(len(indices), 3, crop, crop, dtype=torch.uint8)
        for k, idx in enumerate(indices):
            y = random.randint(0, h - crop) if random_offsets else centre_offset(h, crop)
            x = random.randint(0, w - crop) if random_offsets else centre_offset(w, crop)
            out[k] = self.images[idx, :, y:y + crop, x:x + crop]
        batch = out.float() / 255
        if jitter > 0:
            batch = colour_jitter(batch, jitter)
        return NORMALIZE(batch)

    def batches(self, pairs, batch, crop, jitter, swap_prob, shuffle):
        """(db, query, dt, dq) batches of the pairs, swap augmentation applied."""
        order = list(range(len(pairs)))
        if shuffle:
            random.shuffle(order)
        for start in range(0, len(order), batch):
            chunk = [pairs[k] for k in order[start:start + batch]]
            if shuffle and len(chunk) < batch and len(order) > batch:
                break  # drop the last, partial batch: its BatchNorm statistics are noisy
            chunk = [(j, i) if random.random() < swap_prob else (i, j) for i, j in chunk]
            labels = [relative(self.items[i][2], self.items[j][2]) for i, j in chunk]
            dq = torch.tensor(np.array([l[0] for l in labels]), dtype=torch.float32)
            dt = torch.tensor(np.array([l[1] for l in labels]), dtype=torch.float32)
            db = self.crops([i for i, _ in chunk], crop, shuffle, jitter)
            q = self.crops([j for _, j in chunk], crop, shuffle, jitter)
            yield db, q, dt, dq


def colour_jitter(batch, strength):
    """Brightness, contrast and saturation factors drawn per image from
    [1 - strength, 1 + strength] (torchvision's ColorJitter without hue, in a
    fixed order) on a (n, 3, h, w) batch in [0, 1]."""
    n = batch.shape[0]
    factor = lambda: (1 + strength * (2 * torch.rand(n, 1, 1, 1) - 1)).clamp(min=0)
    grey = lambda b: (0.299 * b[:, 0:1] + 0.587 * b[:, 1:2] + 0.114 * b[:, 2:3])
    batch = (batch * factor()).clamp(0, 1)
    mean = grey(batch).mean(dim=(2, 3), keepdim=True)
    c = factor()
    batch = (c * batch + (1 - c) * mean).clamp(0, 1)
    s = factor()
    return (s * batch + (1 - s) * grey(batch)).clamp(0, 1)


def export(model, path, dtype=torch.float16, resize=256, crop=224, train_scenes=()):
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
    if train_scenes:
        # pairloc demo names the scenes a model has never seen.
        metadata["pairloc.train_scenes"] = ",".join(sorted(train_scenes))
    save_file(tensors, path, metadata=metadata)


def embed(model, data, crop, device, batch=256):
    """L2-normalised backbone descriptors of a preloaded set's centre crops,
    cropped a batch at a time (the whole set as floats would not need to fit)."""
    model.eval()
    out = []
    with torch.no_grad():
        for start in range(0, len(data.items), batch):
            x = data.crops(range(start, min(start + batch, len(data.items))), crop, False, 0.0)
            out.append(torch.nn.functional.normalize(model.backbone(x.to(device, memory_format=torch.channels_last)).cpu(), dim=1))
    model.train()
    return torch.cat(out)


def retrieval_check(model, db, queries, crop, device):
    """Top-1 cosine retrieval of each validation image among the training
    images: (median distance to the retrieved camera in metres, share of
    queries that retrieved their own scene) -- the retrieval-only baseline's
    translation error, which the fused poses must beat."""
    d_db = embed(model, db, crop, device)
    d_q = embed(model, queries, crop, device)
    top = (d_q @ d_db.T).argmax(dim=1).tolist()
    dist = [float(np.linalg.norm(queries.items[k][2][:3, 3] - db.items[t][2][:3, 3])) for k, t in enumerate(top)]
    same = sum(queries.items[k][1] == db.items[t][1] for k, t in enumerate(top)) / len(top)
    return statistics.median(dist), same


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
    ap.add_argument("--schedule", default="step", choices=["step", "cosine"], help="step: lr x gamma every --lr-step epochs; cosine: to 0 over --epochs")
    ap.add_argument("--lr-step", type=int, default=50)
    ap.add_argument("--lr-gamma", type=float, default=0.1)
    ap.add_argument("--momentum", type=float, default=0.9)
    ap.add_argument("--weight-decay", type=float, default=1e-5)
    ap.add_argument("--beta", type=float, default=1.0)
    ap.add_argument("--retrieval-weight", type=float, default=0.0,
                    help="weight of an auxiliary InfoNCE retrieval loss on the descriptors (not in the paper; 0: off)")
    ap.add_argument("--temperature", type=float, default=0.1, help="of the retrieval loss")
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
    ap.add_argument("--preload", action="store_true", help="decode and resize every image once into memory (fast; images of one size)")
    ap.add_argument("--retrieval-every", type=int, default=5, help="with --preload: top-1 retrieval check every N epochs (0: never)")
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
    val_pairs = build_pairs(val_items, seed=1)
    if args.preload:
        started_loading = time.time()
        train_set, val_set = Preloaded(train_items, args.resize), Preloaded(val_items, args.resize)
        print(f"preloaded {len(train_items) + len(val_items)} images in {time.time() - started_loading:.0f} s", flush=True)
        val_loader = lambda: val_set.batches(val_pairs, args.batch, args.crop, 0.0, 0.0, shuffle=False)
    else:
        val = Pairs(val_items, val_pairs, val_tf, 0.0)
        val_loader = lambda: torch.utils.data.DataLoader(val, batch_size=args.batch, num_workers=args.workers)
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
    if args.schedule == "step":
        sched = torch.optim.lr_scheduler.StepLR(opt, args.lr_step, args.lr_gamma)
    else:
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, args.epochs)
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
        if args.preload:
            loader = train_set.batches(pairs, args.batch, args.crop, args.jitter, args.swap, shuffle=True)
        else:
            loader = torch.utils.data.DataLoader(Pairs(train_items, pairs, train_tf, args.swap), batch_size=args.batch,
                                                 shuffle=True, num_workers=args.workers, drop_last=len(pairs) > args.batch)
        losses = []
        for db, q, dt, dq in loader:
            to = lambda x: x.to(device, memory_format=torch.channels_last, non_blocking=True)
            t, r, f_db, f_q = model(to(db), to(q), with_features=True)
            loss = paper_loss(t, r, dt.to(device), dq.to(device), args.beta)
            if args.retrieval_weight > 0:
                loss = loss + args.retrieval_weight * retrieval_loss(f_db, f_q, args.temperature)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
        sched.step()
        t_med, r_med = evaluate(model, val_loader(), device) if val_pairs else (float("nan"), float("nan"))
        minutes = (time.time() - started) / 60
        retrieval = ""
        if args.preload and val_pairs and args.retrieval_every and (epoch + 1) % args.retrieval_every == 0:
            dist, same = retrieval_check(model, train_set, val_set, args.crop, device)
            retrieval = f", top-1 retrieval {dist:.2f} m ({100 * same:.0f} % own scene)"
        print(f"epoch {epoch + 1}: loss {statistics.mean(losses):.4f}, lr {opt.param_groups[0]['lr']:.2g}, validation median direction error {t_med:.1f} deg, "
              f"rotation error {r_med:.1f} deg{retrieval}, {minutes:.1f} min", flush=True)
        if args.checkpoint:
            torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(), "epoch": epoch}, args.checkpoint)
        if args.max_minutes and minutes > args.max_minutes:
            print("time budget reached")
            break
    model.eval().cpu()
    export(model, args.out, torch.float16 if args.dtype == "f16" else torch.float32, args.resize, args.crop,
           {scene for _, scene, _ in train_items})
    print(f"exported {args.out}")


if __name__ == "__main__":
    main()
