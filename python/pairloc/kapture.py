"""pairloc's poses to and from kapture (NAVER LABS' format, which hloc and
kapture-localization read): a kapture folder's `sensors/trajectories.txt`
(world-to-device: qw, qx, qy, qz, tx, ty, tz, as COLMAP's images.txt),
`sensors/records_camera.txt` and `sensors/sensors.txt`.

    python -m pairloc.kapture export poses.jsonl OUT_DIR [--device query]
        `pairloc localize --format jsonl` results -> a kapture folder
    python -m pairloc.kapture import KAPTURE_DIR out.csv
        a kapture folder's posed images -> a pairloc CSV dataset
        (path,qw,qx,qy,qz,x,y,z camera-to-world, plus fx,fy,cx,cy where
        the sensor is a pinhole camera), for `pairloc map build --dataset out.csv`

pairloc's poses are camera-to-world (rotation R, centre C; docs/formats.md);
kapture's are world-to-camera: q' = conj(q), t = -R^T C.
"""
import argparse
import csv
import json
import math
import os

HEADER = "# kapture format: 1.1\n"


def _rotate(q, v):
    """v rotated by the unit quaternion q = (w, x, y, z)."""
    w, x, y, z = q
    tx, ty, tz = 2 * (y * v[2] - z * v[1]), 2 * (z * v[0] - x * v[2]), 2 * (x * v[1] - y * v[0])
    return [v[0] + w * tx + (y * tz - z * ty), v[1] + w * ty + (z * tx - x * tz), v[2] + w * tz + (x * ty - y * tx)]


def world_to_camera(rotation, centre):
    """A camera-to-world pose (wxyz, centre) as kapture's (wxyz, t)."""
    q = [rotation[0], -rotation[1], -rotation[2], -rotation[3]]
    t = [-c for c in _rotate(q, centre)]
    return q, t


def camera_to_world(q, t):
    """kapture's world-to-camera (wxyz, t) as pairloc's (wxyz, centre)."""
    rotation = [q[0], -q[1], -q[2], -q[3]]
    centre = [-c for c in _rotate(rotation, t)]
    return rotation, centre


def _rows(path):
    """A kapture text table's rows (comments and blank lines skipped)."""
    with open(path) as f:
        for number, line in enumerate(f, 1):
            if line.strip() and not line.lstrip().startswith("#"):
                yield number, [field.strip() for field in line.split(",")]


def export(records, out_dir, device="query"):
    """Writes `records` (dicts of `pairloc localize --format jsonl`, or its
    lines) as a kapture folder: timestamps are the records' order."""
    sensors = os.path.join(out_dir, "sensors")
    os.makedirs(sensors, exist_ok=True)
    records = [json.loads(r) if isinstance(r, str) else r for r in records]
    with open(os.path.join(sensors, "sensors.txt"), "w") as f:
        f.write(HEADER + "# sensor_device_id, name, sensor_type, [sensor_params]+\n")
        f.write(f"{device}, {device}, camera, UNKNOWN_CAMERA\n")
    with open(os.path.join(sensors, "trajectories.txt"), "w") as f:
        f.write(HEADER + "# timestamp, device_id, qw, qx, qy, qz, tx, ty, tz\n")
        for i, r in enumerate(records):
            q, t = world_to_camera(r["rotation"], r["position"])
            f.write(", ".join([str(i), device] + [repr(float(v)) for v in q + t]) + "\n")
    with open(os.path.join(sensors, "records_camera.txt"), "w") as f:
        f.write(HEADER + "# timestamp, device_id, image_path\n")
        for i, r in enumerate(records):
            f.write(f"{i}, {device}, {r['image']}\n")
    return len(records)


def read(kapture_dir):
    """A kapture folder's posed images: a list of dicts with `image` (the
    path, absolute under sensors/records_data/ where relative), `rotation`
    (wxyz) and `position` (camera-to-world), and `camera` (fx, fy, cx, cy)
    where the sensor is a pinhole camera. Malformed lines raise ValueError
    naming the file and line."""
    sensors = os.path.join(kapture_dir, "sensors")
    poses = {}
    trajectories = os.path.join(sensors, "trajectories.txt")
    for number, row in _rows(trajectories):
        if len(row) != 9:
            raise ValueError(f"{trajectories}:{number}: expected timestamp, device_id, qw, qx, qy, qz, tx, ty, tz")
        try:
            values = [float(v) for v in row[2:]]
        except ValueError:
            raise ValueError(f"{trajectories}:{number}: not a number in {row[2:]}") from None
        norm = math.sqrt(sum(v * v for v in values[:4]))
        if not norm > 0 or not all(math.isfinite(v) for v in values):
            raise ValueError(f"{trajectories}:{number}: not a pose")
        q = [v / norm for v in values[:4]]
        poses[(row[0], row[1])] = camera_to_world(q, values[4:])
    cameras = {}
    sensors_txt = os.path.join(sensors, "sensors.txt")
    if os.path.exists(sensors_txt):
        for number, row in _rows(sensors_txt):
            if len(row) >= 4 and row[2] == "camera":
                cameras[row[0]] = _pinhole(row[3], row[4:])
    images = []
    records = os.path.join(sensors, "records_camera.txt")
    for number, row in _rows(records):
        if len(row) < 3:
            raise ValueError(f"{records}:{number}: expected timestamp, device_id, image_path")
        pose = poses.get((row[0], row[1]))
        if pose is None:
            continue
        path = row[2] if os.path.isabs(row[2]) else os.path.join(sensors, "records_data", row[2])
        images.append({"image": path, "rotation": pose[0], "position": pose[1], "camera": cameras.get(row[1])})
    return images


def _pinhole(model, params):
    """(fx, fy, cx, cy) of kapture's (COLMAP's) pinhole-based models; None
    for others. kapture writes width and height first."""
    try:
        p = [float(v) for v in params]
    except ValueError:
        return None
    if model == "SIMPLE_PINHOLE" and len(p) >= 5:
        return (p[2], p[2], p[3], p[4])
    if model in ("PINHOLE", "OPENCV", "FULL_OPENCV") and len(p) >= 6:
        return (p[2], p[3], p[4], p[5])
    return None


def to_csv(kapture_dir, out_csv):
    """A kapture folder's posed images as a pairloc CSV dataset."""
    images = read(kapture_dir)
    with_camera = bool(images) and all(i["camera"] for i in images)
    with open(out_csv, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["path", "qw", "qx", "qy", "qz", "x", "y", "z"] + (["fx", "fy", "cx", "cy"] if with_camera else []))
        for i in images:
            writer.writerow([i["image"]] + [repr(float(v)) for v in i["rotation"] + i["position"]] + (list(i["camera"]) if with_camera else []))
    return len(images)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m pairloc.kapture", description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    out = commands.add_parser("export", help="pairloc localize JSON Lines -> a kapture folder")
    out.add_argument("jsonl")
    out.add_argument("out_dir")
    out.add_argument("--device", default="query")
    into = commands.add_parser("import", help="a kapture folder -> a pairloc CSV dataset")
    into.add_argument("kapture_dir")
    into.add_argument("out_csv")
    args = parser.parse_args(argv)
    if args.command == "export":
        with open(args.jsonl) as f:
            n = export([line for line in f if line.strip()], args.out_dir, args.device)
        print(f"wrote {n} poses to {args.out_dir}/sensors/trajectories.txt")
    else:
        n = to_csv(args.kapture_dir, args.out_csv)
        print(f"wrote {n} posed images to {args.out_csv}")


if __name__ == "__main__":
    main()
