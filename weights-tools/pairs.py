"""Datasets in the 7-Scenes layout, relative-pose labels and the pair builder
for training (conventions of shared/conventions.md: camera-to-world poses,
quaternions (w, x, y, z) with w >= 0, dR = R_db^T R_q, dt = C_q - C_db in
the world frame)."""
import glob
import math
import os

import numpy as np


def read_split(path):
    seqs = []
    for line in open(path):
        line = line.strip()
        if line and not line.startswith("#"):
            digits = "".join(ch for ch in line if ch.isdigit())
            seqs.append(int(digits))
    return seqs


def scenes(root):
    if os.path.isfile(os.path.join(root, "TrainSplit.txt")) or os.path.isfile(os.path.join(root, "TestSplit.txt")):
        return [root]
    return sorted(d for d in glob.glob(os.path.join(root, "*")) if os.path.isfile(os.path.join(d, "TrainSplit.txt")))


def read_dataset(root, split, exclude=()):
    """[(image path, scene, 4x4 camera-to-world)] of a split."""
    items = []
    for scene_dir in scenes(root):
        scene = os.path.basename(os.path.normpath(scene_dir))
        if scene in exclude:
            continue
        split_file = os.path.join(scene_dir, "TrainSplit.txt" if split == "train" else "TestSplit.txt")
        if not os.path.isfile(split_file):
            continue
        for s in read_split(split_file):
            for color in sorted(glob.glob(os.path.join(scene_dir, f"seq-{s:02d}", "frame-*.color.png"))):
                pose = np.loadtxt(color.replace(".color.png", ".pose.txt")).reshape(4, 4)
                items.append((color, scene, pose))
    return items


def rot_to_quat(r):
    """Rotation matrix to (w, x, y, z), w >= 0."""
    m = r
    t = np.trace(m)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.array(q) / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def relative(db_pose, q_pose):
    """(dq, dt) of a (db, query) pair: dq = quat(R_db^T R_q), dt = C_q - C_db."""
    dr = db_pose[:3, :3].T @ q_pose[:3, :3]
    return rot_to_quat(dr), q_pose[:3, 3] - db_pose[:3, 3]


def conjugate(q):
    return np.array([q[0], -q[1], -q[2], -q[3]])


def angle_deg(r_a, r_b):
    c = (np.trace(r_a.T @ r_b) - 1) / 2
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def build_pairs(items, rot_band=(7.0, 54.0), base_band=(0.2, 2.2), seed=0):
    """For each image a partner from the same scene whose relative rotation
    and baseline lie in the bands (the authors' validation pairs: 5-95 % at
    7-54 deg and 0.19-2.18 m). Where none does, the partner whose rotation
    and baseline are nearest the bands' middle. Returns [(db, query)] index pairs."""
    rng = np.random.default_rng(seed)
    by_scene = {}
    for i, (_, scene, _) in enumerate(items):
        by_scene.setdefault(scene, []).append(i)
    mid_r, mid_b = sum(rot_band) / 2, sum(base_band) / 2
    partner = {}
    for members in by_scene.values():
        if len(members) < 2:
            continue
        rotations = np.stack([items[i][2][:3, :3] for i in members])
        centres = np.stack([items[i][2][:3, 3] for i in members])
        # Angle of R_i^T R_j from its trace, for all pairs of the scene at once.
        cos = (np.einsum("iab,jab->ij", rotations, rotations) - 1) / 2
        rots = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        bases = np.linalg.norm(centres[:, None, :] - centres[None, :, :], axis=2)
        ok = (rots >= rot_band[0]) & (rots <= rot_band[1]) & (bases >= base_band[0]) & (bases <= base_band[1])
        cost = np.abs(rots - mid_r) / (rot_band[1] - rot_band[0]) + np.abs(bases - mid_b) / (base_band[1] - base_band[0])
        np.fill_diagonal(ok, False)
        np.fill_diagonal(cost, np.inf)
        for row, i in enumerate(members):
            candidates = np.flatnonzero(ok[row])
            col = int(rng.choice(candidates)) if len(candidates) else int(np.argmin(cost[row]))
            partner[i] = members[col]
    return [(partner[i], i) for i in range(len(items)) if i in partner]
