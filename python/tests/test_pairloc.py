"""pairloc from Python against the command line, on the committed 7-Scenes
fixture (two scenes, two frames each) and the bundled model.

The CLI (target/release/pairloc, or $PAIRLOC_BIN) builds the map with its
features and localizes the test split; the package must give the same
records for the same images, passed as paths, bytes and arrays. Run by
scripts/test.sh after `pip install ./python`.
"""
import json
import os
import re
import shutil
import subprocess

import numpy as np
import pytest

import pairloc

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
MODEL = os.path.join(ROOT, "models", "pairloc-synth-r18.safetensors")
DATASET = os.path.join(ROOT, "tests", "fixtures", "datasets", "seven_scenes")
BIN = os.environ.get("PAIRLOC_BIN", os.path.join(ROOT, "target", "release", "pairloc"))
# The CLI encodes its images in a batch, the package one at a time: the
# same kernels, summed in another order, so numbers agree to float
# rounding (retrieval scores 1.8e-7 apart on lavapipe); strings, counts
# and flags are equal.
FLOAT_TOLERANCE = 1e-6


def cli(*args):
    done = subprocess.run([BIN, *args], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return done


def fixture_images():
    images = []
    for scene in sorted(os.listdir(DATASET)):
        split = os.path.join(DATASET, scene, "TestSplit.txt")
        for line in open(split).read().split():
            seq = f"seq-{int(line.replace('sequence', '')):02d}"
            folder = os.path.join(DATASET, scene, seq)
            images += sorted(os.path.join(folder, f) for f in os.listdir(folder) if f.endswith(".color.png"))
    return images


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(map path, images, the CLI's records by image)."""
    work = tmp_path_factory.mktemp("pairloc")
    map_path = str(work / "fixture.map")
    cli("map", "build", "--weights", MODEL, "--dataset", DATASET, "--intrinsics", "7scenes", "--out", map_path)
    images = fixture_images()
    assert images, "the fixture has no test images"
    out = str(work / "cli.jsonl")
    cli("localize", "--weights", MODEL, "--map", map_path, "--relpose", "hybrid", "--intrinsics", "7scenes", "--out", out, *images)
    records = [json.loads(line) for line in open(out)]
    return map_path, images, {r["image"]: r for r in records}


def assert_same(ours, theirs, where):
    if isinstance(ours, dict):
        assert set(ours) == set(theirs), where
        for key in ours:
            assert_same(ours[key], theirs[key], f"{where}.{key}")
    elif isinstance(ours, list):
        assert len(ours) == len(theirs), where
        for i, (a, b) in enumerate(zip(ours, theirs)):
            assert_same(a, b, f"{where}[{i}]")
    elif isinstance(ours, float) and not isinstance(theirs, bool):
        assert abs(ours - theirs) <= FLOAT_TOLERANCE, (where, ours, theirs)
    else:
        assert ours == theirs, (where, ours, theirs)


def assert_same_record(ours, theirs):
    assert_same(ours, theirs, "record")


def localizer(map_path):
    return pairloc.Localizer(MODEL, map_path, relpose="hybrid", intrinsics="7scenes")


def test_localize_matches_the_cli(built):
    map_path, images, by_image = built
    loc = localizer(map_path)
    assert loc.relpose == "hybrid"
    for image in images:
        assert_same_record(loc.localize(image), by_image[image])


def test_options_left_out_are_the_clis_defaults(built):
    """(They once were not: 10 candidates here against the CLI's 30.)"""
    map_path, _, _ = built
    help_text = cli("localize", "--help").stdout
    found = re.search(r"--candidates <CANDIDATES>.*?\[default: (\d+)\]", help_text, re.S)
    assert found, help_text
    assert localizer(map_path).candidates == int(found.group(1))
    assert pairloc.Localizer(MODEL, map_path, relpose="hybrid", intrinsics="7scenes", candidates=7).candidates == 7
    assert pairloc.Localizer(MODEL, map_path, relpose="learned").candidates is None


def test_paths_bytes_and_arrays_give_one_pose(built):
    map_path, images, by_image = built
    loc = localizer(map_path)
    image = images[0]
    from_bytes = loc.localize(open(image, "rb").read(), name=image)
    assert_same_record(from_bytes, by_image[image])
    # The array: the PNG's pixels decoded here (zlib and the PNG filters),
    # not by the engine's decoder.
    rgb = decoded_rgb(image)
    assert rgb.shape[2] == 3
    assert_same_record(loc.localize(rgb, name=image), by_image[image])
    for path, record in zip(images, loc.localize_batch(images)):
        assert_same_record(record, by_image[path])


def decoded_rgb(path):
    """The PNG's RGB pixels (8-bit RGB fixtures), through the stdlib: zlib
    and the PNG filters."""
    import struct
    import zlib

    data = open(path, "rb").read()
    pos, chunks = 8, []
    width = height = None
    while pos < len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        if kind == b"IHDR":
            width, height, depth, color = struct.unpack(">IIBB", body[:10])
            assert depth == 8 and color == 2, "an 8-bit RGB PNG"
        elif kind == b"IDAT":
            chunks.append(body)
        pos += 12 + length
    raw = zlib.decompress(b"".join(chunks))
    stride = width * 3
    out = np.zeros((height, stride), dtype=np.int32)
    previous = np.zeros(stride, dtype=np.int32)
    for y in range(height):
        f = raw[y * (stride + 1)]
        line = np.frombuffer(raw, dtype=np.uint8, count=stride, offset=y * (stride + 1) + 1).astype(np.int32)
        row = np.zeros(stride, dtype=np.int32)
        for x in range(stride):
            a = row[x - 3] if x >= 3 else 0
            b = previous[x]
            c = previous[x - 3] if x >= 3 else 0
            if f == 0:
                p = 0
            elif f == 1:
                p = a
            elif f == 2:
                p = b
            elif f == 3:
                p = (a + b) // 2
            else:
                pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                p = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
            row[x] = (line[x] + p) & 255
        out[y] = row
        previous = row
    return out.astype(np.uint8).reshape(height, width, 3)


def test_bad_input_raises_clear_exceptions(built, tmp_path):
    map_path, images, _ = built
    loc = localizer(map_path)
    with pytest.raises(ValueError, match="uint8"):
        loc.localize(np.zeros((48, 64, 3), dtype=np.float32))
    with pytest.raises(ValueError, match="height x width x 3"):
        loc.localize(np.zeros((48, 64), dtype=np.uint8))
    with pytest.raises(TypeError):
        loc.localize(12)
    with pytest.raises(OSError, match="no-such.png"):
        loc.localize(str(tmp_path / "no-such.png"))
    with pytest.raises(OSError, match="no-such.png"):
        loc.localize_batch([images[0], str(tmp_path / "no-such.png")])
    (tmp_path / "broken.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="broken.png"):
        loc.localize_batch([str(tmp_path / "broken.png")])
    with pytest.raises(ValueError, match="<bytes>"):
        loc.localize(b"not an image")
    with pytest.raises(OSError):
        pairloc.Localizer(MODEL, str(tmp_path / "missing.map"))
    with pytest.raises(ValueError, match="relpose"):
        pairloc.Localizer(MODEL, map_path, relpose="magic")
    # A map made with other weights.
    other = str(tmp_path / "other.map")
    cli("map", "build", "--weights", "synthetic:resnet18", "--dataset", DATASET, "--no-features", "--out", other)
    with pytest.raises(ValueError):
        pairloc.Localizer(MODEL, other)


def write_png(path, rgb):
    """An 8-bit RGB PNG of `rgb` (height x width x 3), unfiltered rows."""
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    height, width, _ = rgb.shape
    rows = b"".join(b"\x00" + rgb[y].astype(np.uint8).tobytes() for y in range(height))
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


def test_a_frame_that_cannot_be_localized_costs_its_record_not_its_batch(built, tmp_path):
    # What Ray's workers call (pairloc.ray): one batch of files, a record or
    # an error each. A photo of another aspect ratio than the 7scenes
    # camera's between two fixture frames: its error, named; theirs, the
    # CLI's records.
    map_path, images, by_image = built
    loc = localizer(map_path)
    odd = tmp_path / "odd.png"
    write_png(odd, np.random.default_rng(7).integers(0, 256, (400, 600, 3)))
    paths = [images[0], str(odd), images[1]]
    (first, none, last), errors = zip(*[(line, error) for line, error, _ in loc._inner.localize_files(paths, 0, len(paths))])
    assert errors[0] == errors[2] == "" and none == "", errors
    assert "odd.png" in errors[1] and "600x400" in errors[1], errors[1]
    assert_same_record(json.loads(first), by_image[images[0]])
    assert_same_record(json.loads(last), by_image[images[1]])
    # localize_batch raises for it, naming it, as for an unreadable file.
    with pytest.raises(ValueError, match="odd.png"):
        loc.localize_batch(paths)


def test_random_arrays_and_bytes_never_crash(built):
    map_path, images, _ = built
    loc = localizer(map_path)
    rng = np.random.default_rng(7)
    png = open(images[0], "rb").read()
    for trial in range(60):
        kind = trial % 4
        if kind == 0:
            shape = tuple(int(s) for s in rng.integers(0, 40, size=rng.integers(1, 5)))
            value = rng.integers(0, 256, size=shape).astype(rng.choice([np.uint8, np.int16, np.float64]))
        elif kind == 1:
            value = rng.integers(0, 256, size=(int(rng.integers(1, 70)), int(rng.integers(1, 70)), 3)).astype(np.uint8)
        elif kind == 2:
            value = bytes(rng.integers(0, 256, size=int(rng.integers(0, 2000))).astype(np.uint8))
        else:
            cut = bytearray(png[: int(rng.integers(0, len(png)))])
            if cut:
                cut[int(rng.integers(0, len(cut)))] ^= 0xFF
            value = bytes(cut)
        try:
            record = loc.localize(value)
        except (ValueError, TypeError):
            continue
        assert set(record) >= {"pose", "confidence", "image"}


def test_embed_matches_the_cli(built, tmp_path):
    _, images, _ = built
    rows = pairloc.embed(MODEL, images, resize=256, crop=224)
    assert rows.shape == (len(images), 512) and rows.dtype == np.float32
    out = str(tmp_path / "cli.npy")
    cli("embed", "--weights", MODEL, "--resize", "256", "--crop", "224", "--out", out, *images)
    assert np.allclose(rows, np.load(out), rtol=0, atol=1e-6)


def test_build_and_add_to_map_as_the_cli(built, tmp_path):
    map_path, _, _ = built
    ours = tmp_path / "py.map"
    made = pairloc.build_map(MODEL, DATASET, ours, intrinsics="7scenes")
    assert made["added"] == made["images"] == made["with_features"] > 0
    # The map and its features, byte for byte what `pairloc map build` wrote.
    assert ours.read_bytes() == open(map_path, "rb").read()
    assert ours.with_suffix(".features").read_bytes() == open(os.path.splitext(map_path)[0] + ".features", "rb").read()
    # Adding the test split adds its images, and adding again adds nothing.
    grown = pairloc.add_to_map(MODEL, DATASET, ours, split="test", intrinsics="7scenes")
    assert grown["added"] > 0 and grown["images"] == made["images"] + grown["added"] and grown["with_features"] == grown["added"]
    again = pairloc.add_to_map(MODEL, DATASET, ours, split="test", intrinsics="7scenes")
    assert again == {"added": 0, "images": grown["images"], "with_features": 0}
    # A map built anew in its place takes the old one's features away (they
    # may be of other pixels under the same paths).
    rebuilt = pairloc.build_map(MODEL, DATASET, ours, features=False)
    assert rebuilt == {"added": made["images"], "images": made["images"], "with_features": 0}
    assert not ours.with_suffix(".features").exists()
    with pytest.raises(ValueError):
        pairloc.add_to_map("synthetic:resnet18", DATASET, ours)
    with pytest.raises(ValueError, match="split"):
        pairloc.build_map(MODEL, DATASET, tmp_path / "x.map", split="validation")


def test_fuse_as_the_cli(tmp_path):
    # Five map cameras around a query at (1, 2, 0.5), exact relative poses
    # (the translations scaled, as a network's are).
    truth = [1.0, 2.0, 0.5]
    neighbours = []
    for offset in [[1.5, 0.2, -0.3], [-0.8, 1.1, 0.4], [0.3, -1.2, 1.0], [-1.0, -0.4, -1.3], [0.6, 0.9, 1.7]]:
        centre = [t + o for t, o in zip(truth, offset)]
        neighbours.append({"position": centre, "rotation": [1, 0, 0, 0], "relative_rotation": [1, 0, 0, 0],
                           "relative_translation": [3 * (t - c) for t, c in zip(truth, centre)]})
    record = {"neighbours": neighbours}
    fused = pairloc.fuse(record)
    assert np.allclose(fused["position"], truth, atol=1e-9)
    line = tmp_path / "q.jsonl"
    line.write_text(json.dumps(record) + "\n")
    assert fused == json.loads(cli("fuse", "--input", str(line)).stdout)
    with pytest.raises(ValueError):
        pairloc.fuse({"neighbours": []})
    with pytest.raises(ValueError):
        pairloc.fuse("not json")


@pytest.mark.parametrize("top", [5, 3])
def test_evaluate_as_the_cli(built, tmp_path, top):
    map_path, _, _ = built
    ours = pairloc.evaluate(MODEL, map_path, DATASET, relpose="hybrid", intrinsics="7scenes", top=top)
    report = tmp_path / "report.json"
    cli("eval", "--weights", MODEL, "--map", map_path, "--dataset", DATASET, "--relpose", "hybrid", "--intrinsics", "7scenes",
        "--top", str(top), "--report", str(report))
    theirs = json.load(open(report))
    # Stage times differ from run to run (their names do not); the rest is the same.
    assert [s["stage"] for s in ours.pop("stage_ms")] == [s["stage"] for s in theirs.pop("stage_ms")]
    assert_same(ours, theirs, "report")


def test_kapture_export_matches_colmap_and_imports_back(built, tmp_path):
    from pairloc import kapture

    map_path, images, by_image = built
    records = [by_image[p] for p in images]
    kapture.export(records, tmp_path / "k")
    # The trajectories against the world-to-camera poses `pairloc localize
    # --format colmap` writes for the same images (the Rust writer).
    colmap = tmp_path / "poses.txt"
    cli("localize", "--weights", MODEL, "--map", map_path, "--relpose", "hybrid", "--intrinsics", "7scenes", "--format", "colmap",
        "--out", str(colmap), *images)
    theirs = [line.split() for line in open(colmap) if line.strip() and not line.startswith("#")]
    ours = [line.split(", ") for line in open(tmp_path / "k" / "sensors" / "trajectories.txt") if not line.startswith("#")]
    assert len(ours) == len(theirs) == len(images)
    for a, b in zip(ours, theirs):
        assert b[-1] == images[int(a[0])] or b[-1].endswith(os.path.basename(images[int(a[0])]))
        assert np.allclose([float(v) for v in a[2:9]], [float(v) for v in b[1:8]], atol=1e-9)
    # Back: the kapture folder read as posed images gives the records' poses.
    back = kapture.read(tmp_path / "k")
    for r, image in zip(records, back):
        assert np.allclose(image["rotation"], r["rotation"], atol=1e-12) and np.allclose(image["position"], r["position"], atol=1e-12)
    # A kapture map with a pinhole camera becomes a CSV dataset pairloc maps.
    sensors = tmp_path / "k" / "sensors"
    sensors.joinpath("sensors.txt").write_text("# kapture format: 1.1\nquery, query, camera, PINHOLE, 64, 48, 52.5, 52.5, 32, 24\n")
    sensors.joinpath("records_camera.txt").write_text(
        "# kapture format: 1.1\n" + "".join(f"{i}, query, {p}\n" for i, p in enumerate(images)))
    csv_path = tmp_path / "k.csv"
    assert kapture.to_csv(tmp_path / "k", csv_path) == len(images)
    header = open(csv_path).readline().strip().split(",")
    assert header == ["path", "qw", "qx", "qy", "qz", "x", "y", "z", "fx", "fy", "cx", "cy"]
    cli("map", "build", "--weights", MODEL, "--dataset", str(csv_path), "--no-features", "--out", str(tmp_path / "k.map"))
    bad = tmp_path / "bad"
    (bad / "sensors").mkdir(parents=True)
    (bad / "sensors" / "trajectories.txt").write_text("0, query, 1, 0, 0\n")
    with pytest.raises(ValueError, match="trajectories.txt:1"):
        kapture.read(bad)
