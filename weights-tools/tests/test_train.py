"""Tests of the trainer: pair builder, loss, swap algebra, and export (pairloc
on the exported file gives PyTorch's outputs). The export test runs the
pairloc binary: $PAIRLOC_BIN, else target/release/pairloc (built by
`cargo test --release`)."""
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from pairs import angle_deg, build_pairs, conjugate, relative, rot_to_quat  # noqa: E402
from train import Preloaded, RelPoseNet, colour_jitter, export, paper_loss, retrieval_loss  # noqa: E402

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def random_pose(rng, spread=2.0):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = rng.normal(size=3) * spread
    return m


def quat_to_rot(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_relative_pose_follows_the_conventions():
    rng = np.random.default_rng(0)
    for _ in range(20):
        db, q = random_pose(rng), random_pose(rng)
        dq, dt = relative(db, q)
        assert dq[0] >= 0
        assert np.allclose(db[:3, :3] @ quat_to_rot(dq), q[:3, :3], atol=1e-9)  # R_q = R_db dR
        assert np.allclose(db[:3, 3] + dt, q[:3, 3])  # dt = C_q - C_db, world frame


def test_swap_conjugates_dq_and_negates_dt():
    rng = np.random.default_rng(1)
    for _ in range(20):
        a, b = random_pose(rng), random_pose(rng)
        dq, dt = relative(a, b)
        sq, st = relative(b, a)
        c = conjugate(dq)
        c = c if c[0] >= 0 else -c
        assert np.allclose(sq, c, atol=1e-9) and np.allclose(st, -dt)


def test_paper_loss():
    t = torch.tensor([[1.0, 0.0, 0.0], [0.0, 3.0, 4.0]])
    q = torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    t_gt = torch.zeros(2, 3)
    q_gt = torch.tensor([[1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    # |t| + beta |q - q_gt|: (1 + 0) and (5 + sqrt(2)), mean, beta = 2 on the second term.
    assert paper_loss(t, q, t_gt, q_gt, beta=2.0).item() == pytest.approx((1 + 5 + 2 * math.sqrt(2)) / 2)


def test_retrieval_loss_rewards_matching_pairs_over_the_batch():
    torch.manual_seed(1)
    places = torch.nn.functional.normalize(torch.randn(6, 32), dim=1)
    # Each pair's two images: one place, different scale (the loss is on cosines).
    matched = retrieval_loss(places, 3 * places, temperature=0.1).item()
    shuffled = retrieval_loss(places, places[torch.tensor([1, 2, 3, 4, 5, 0])], temperature=0.1).item()
    assert matched < 0.05 < math.log(6) < shuffled
    # Orthogonal descriptors for everything: every image as likely, log(batch).
    eye = torch.eye(6, 32)
    assert retrieval_loss(eye, torch.eye(6, 32)[torch.tensor([5, 4, 3, 2, 1, 0])], temperature=1e9).item() == pytest.approx(math.log(6), abs=1e-5)


def test_pair_builder_keeps_scenes_and_bands():
    rng = np.random.default_rng(2)
    items = [(f"{s}/{i}.png", s, random_pose(rng, 1.0)) for s in ["a", "b"] for i in range(30)]
    pairs = build_pairs(items, seed=3)
    assert len(pairs) == len(items)
    assert sorted(q for _, q in pairs) == list(range(len(items)))  # every image once as the query
    in_band = 0
    for db, q in pairs:
        assert items[db][1] == items[q][1] and db != q
        rot = angle_deg(items[db][2][:3, :3], items[q][2][:3, :3])
        base = np.linalg.norm(items[db][2][:3, 3] - items[q][2][:3, 3])
        in_band += 7 <= rot <= 54 and 0.2 <= base <= 2.2
    assert in_band >= len(pairs) // 2
    assert build_pairs(items, seed=3) == pairs  # deterministic


def synthetic_images(tmp_path, count, size=(100, 80)):
    from PIL import Image
    rng = np.random.default_rng(5)
    items = []
    for i in range(count):
        path = str(tmp_path / f"{i}.png")
        Image.fromarray(rng.integers(0, 256, size=(size[1], size[0], 3), dtype=np.uint8)).save(path)
        items.append((path, "a", random_pose(rng)))
    return items


# 100x80 resized to 36 is 45x36. Crop 32 leaves 13 and 4 (floor and half
# to even agree); 30 leaves 15 (7.5: 8, floor 7); 29 leaves 16 and 7 (3.5: 4,
# floor 3), so a floored offset fails the last two.
@pytest.mark.parametrize("crop", [32, 30, 29])
def test_preloaded_centre_crops_equal_the_pillow_pipeline(tmp_path, crop):
    from PIL import Image
    from torchvision import transforms
    items = synthetic_images(tmp_path, 3)
    tf = transforms.Compose([transforms.Resize(36), transforms.CenterCrop(crop), transforms.ToTensor(),
                             transforms.Normalize([0.485, 0.456, 0.406], [0.229, 0.224, 0.225])])
    expected = torch.stack([tf(Image.open(p).convert("RGB")) for p, _, _ in items])
    got = Preloaded(items, 36).crops(range(3), crop, random_offsets=False, jitter=0.0)
    assert got.shape == expected.shape
    assert (got - expected).abs().max().item() < 1e-6


def test_preloaded_batches_carry_the_swapped_labels(tmp_path):
    items = synthetic_images(tmp_path, 4)
    data = Preloaded(items, 36)
    pairs = [(0, 1), (2, 3), (1, 3)]
    for swap_prob, flip in [(0.0, False), (1.0, True)]:
        (db, q, dt, dq), = list(data.batches(pairs, 8, 32, 0.0, swap_prob, shuffle=False))
        for k, (i, j) in enumerate(pairs):
            i, j = (j, i) if flip else (i, j)
            want_dq, want_dt = relative(items[i][2], items[j][2])
            assert np.allclose(dt[k].numpy(), want_dt, atol=1e-6) and np.allclose(dq[k].numpy(), want_dq, atol=1e-6)
            assert torch.equal(db[k], data.crops([i], 32, False, 0.0)[0]) and torch.equal(q[k], data.crops([j], 32, False, 0.0)[0])


def test_colour_jitter_stays_in_range_and_zero_is_identity():
    batch = torch.rand(6, 3, 8, 8)
    assert torch.equal(colour_jitter(batch, 0.0), batch)
    jittered = colour_jitter(batch, 0.4)
    assert jittered.min() >= 0 and jittered.max() <= 1
    assert (jittered - batch).abs().max() > 0.01


def pairloc_bin():
    path = os.environ.get("PAIRLOC_BIN", os.path.join(ROOT, "target", "release", "pairloc"))
    assert os.path.exists(path), f"{path} missing: build with `cargo build --release`"
    return path


def test_export_gives_pytorch_outputs_in_pairloc(tmp_path):
    torch.manual_seed(0)
    model = RelPoseNet("resnet18", hidden=96)
    # Non-trivial BatchNorm statistics, so that folding is exercised.
    for m in model.modules():
        if isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
            m.running_mean.uniform_(-0.1, 0.1)
            m.running_var.uniform_(0.5, 1.5)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.1, 0.1)
    model.eval()
    weights = tmp_path / "model.safetensors"
    export(model, str(weights), torch.float32, resize=128, crop=112)
    env = dict(os.environ, XDG_RUNTIME_DIR=os.environ.get("XDG_RUNTIME_DIR", "/tmp"))
    # The head on random descriptor pairs.
    pairs = np.random.default_rng(4).uniform(0, 3, size=(9, 1024)).astype("<f4")
    np.save(tmp_path / "pairs.npy", pairs)
    subprocess.run([pairloc_bin(), "head", "--weights", str(weights), "--input", str(tmp_path / "pairs.npy"),
                    "--out", str(tmp_path / "raw.npy")], check=True, env=env)
    with torch.no_grad():
        t, r = model.head(torch.from_numpy(pairs))
    expected = torch.cat([t, r], dim=1).numpy()
    got = np.load(tmp_path / "raw.npy")
    assert got.shape == (9, 7)
    assert np.abs(got - expected).max() / np.abs(expected).max() < 1e-4
    # The backbone through pairloc's whole image path (the model's 128/112 preprocessing).
    from PIL import Image
    from torchvision import transforms
    image = os.path.join(ROOT, "tests", "fixtures", "images", "chelsea.png")
    subprocess.run([pairloc_bin(), "embed", "--weights", str(weights), "--resize", "128", "--crop", "112",
                    "--out", str(tmp_path / "d.npy"), image], check=True, env=env)
    tf = transforms.Compose([transforms.Resize(128), transforms.CenterCrop(112), transforms.ToTensor(),
                             transforms.Normalize([0.485, 0.456, 0.406], [0.229, 0.224, 0.225])])
    with torch.no_grad():
        ref = model.backbone(tf(Image.open(image).convert("RGB")).unsqueeze(0)).numpy()
    ours = np.load(tmp_path / "d.npy")
    assert np.abs(ours - ref).max() / np.abs(ref).max() < 1e-3
