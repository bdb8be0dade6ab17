"""pairloc.ray on a real Ray cluster of two nodes on 127.0.0.1 (a head and
a second node, started as separate processes by `ray start` and stopped
by the test), against `pairloc localize` on the same 200 rendered images:
every record equal to the CLI's line (the same batches of 8 through the
same engine), one worker killed mid-run (Ray restarts it and runs its
batch again: nothing lost, nothing twice), and --resume after a cut.
"""
import json
import os
import pathlib
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
MODEL = os.path.join(ROOT, "models", "pairloc-synth-r18.safetensors")
BIN = os.environ.get("PAIRLOC_BIN", os.path.join(ROOT, "target", "release", "pairloc"))
RAY = os.path.join(os.path.dirname(sys.executable), "ray")


def run(*args, env=None):
    done = subprocess.run(list(args), capture_output=True, text=True, env=env)
    assert done.returncode == 0, f"{args}: {done.stderr[-3000:]}"
    return done


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """(map, image list file, images, the CLI's lines by image, the CLI's output)."""
    work = tmp_path_factory.mktemp("ray-scene")
    run(BIN, "synth", "--out", str(work / "scene"), "--rooms", "1", "--frames", "400", "--size", "160x120",
        "--train-sequences", "1", "--test-sequences", "1")
    map_path = str(work / "scene.map")
    run(BIN, "map", "build", "--weights", MODEL, "--dataset", str(work / "scene"), "--no-features", "--out", map_path)
    folder = work / "scene" / "room0" / "seq-02"
    images = sorted(str(folder / f) for f in os.listdir(folder) if f.endswith(".color.png"))
    assert len(images) == 200
    listing = work / "images.txt"
    listing.write_text("".join(f"{p}\n" for p in images))
    out = work / "cli.jsonl"
    run(BIN, "localize", "--weights", MODEL, "--map", map_path, "--list", str(listing), "--out", str(out))
    lines = out.read_text().splitlines(keepends=True)
    return map_path, str(listing), images, {json.loads(line)["image"]: line for line in lines}, out


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A head and a second node (one CPU each), their address and env."""
    # Ray's sockets live under its temp folder, whose path must stay short
    # (AF_UNIX paths are at most 107 bytes): not under pytest's.
    work = pathlib.Path(tempfile.mkdtemp(prefix="pl-ray-", dir="/tmp"))
    token = work / "token"
    token.write_text(secrets.token_hex(32))
    env = dict(os.environ, RAY_AUTH_TOKEN_PATH=str(token))
    port = free_port()
    common = ["--num-cpus", "1", "--object-store-memory", "100000000", "--disable-usage-stats"]
    try:
        run(RAY, "start", "--head", "--port", str(port), "--include-dashboard=false", "--temp-dir", str(work / "tmp"), *common, env=env)
        run(RAY, "start", "--address", f"127.0.0.1:{port}", *common, env=env)
        yield f"127.0.0.1:{port}", env
    finally:
        subprocess.run([RAY, "stop", "--force"], capture_output=True, env=env)
        shutil.rmtree(work, ignore_errors=True)


def job(scene, cluster, out, *extra):
    map_path, listing, _, _, _ = scene
    address, env = cluster
    return subprocess.Popen(
        [sys.executable, "-m", "pairloc.ray", "localize", "--address", address, "--weights", MODEL, "--map", map_path,
         "--list", listing, "--out", str(out), "--workers", "2", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def worker_pids():
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                cmdline = open(f"/proc/{entry}/cmdline", "rb").read().decode(errors="replace")
            except OSError:
                continue
            if cmdline.startswith("ray::MapWorker(MapBatches(_Worker))"):
                pids.append(int(entry))
    return pids


def lines_of(out):
    return open(out).read().splitlines(keepends=True) if os.path.exists(out) else []


def assert_equal_to_cli(scene, out):
    _, _, images, cli, _ = scene
    lines = lines_of(out)
    names = [json.loads(line)["image"] for line in lines]
    assert len(names) == len(set(names)), "an image written twice"
    assert set(names) == set(images), f"{len(set(images) - set(names))} images missing"
    for line in lines:
        assert line == cli[json.loads(line)["image"]]


def test_a_killed_worker_loses_nothing(scene, cluster, tmp_path):
    out = tmp_path / "ray.jsonl"
    process = job(scene, cluster, out)
    deadline = time.time() + 240
    while len(lines_of(out)) < 40 and process.poll() is None and time.time() < deadline:
        time.sleep(0.5)
    pids = worker_pids()
    assert pids, "no pairloc worker process to kill"
    os.kill(pids[0], signal.SIGKILL)
    _, stderr = process.communicate(timeout=240)
    assert process.returncode == 0, stderr[-3000:]
    assert len(lines_of(out)) == 200
    assert_equal_to_cli(scene, out)


def test_resume_finishes_a_cut_run(scene, cluster, tmp_path):
    _, _, images, cli, _ = scene
    out = tmp_path / "resumed.jsonl"
    # A run cut after 50 records, in the middle of the 51st.
    kept = [cli[p] for p in images[:50]]
    out.write_text("".join(kept) + cli[images[50]][:40])
    # Begun by `pairloc localize` (its run record beside it), resumed on Ray.
    shutil.copy(str(scene[4]) + ".run", str(out) + ".run")
    process = job(scene, cluster, out, "--resume")
    _, stderr = process.communicate(timeout=240)
    assert process.returncode == 0, stderr[-3000:]
    assert "50 already done" in stderr and "warning" not in stderr, stderr[-3000:]
    assert lines_of(out)[:50] == kept
    assert_equal_to_cli(scene, out)


def test_resume_refuses_a_file_another_run_began(scene, tmp_path):
    """Before any cluster is asked: a file `pairloc localize --top 3` began
    is not this run's (top 5), and another format's file is not JSON Lines;
    both are named and left as they were."""
    import pairloc.ray

    map_path, _, images, _, _ = scene
    out = tmp_path / "top3.jsonl"
    listing = tmp_path / "three.txt"
    listing.write_text("".join(f"{p}\n" for p in images[:3]))
    run(BIN, "localize", "--weights", MODEL, "--map", map_path, "--list", str(listing), "--out", str(out), "--top", "3")
    before = out.read_bytes()
    with pytest.raises(ValueError, match=r"top: 3 then, 5 now"):
        pairloc.ray.localize(None, MODEL, map_path, images, str(out), resume=True)
    assert out.read_bytes() == before
    done = subprocess.run([sys.executable, "-m", "pairloc.ray", "localize", "--weights", MODEL, "--map", map_path, "--list", str(listing),
                           "--out", str(out), "--resume"], capture_output=True, text=True)
    assert done.returncode == 1 and done.stderr.startswith("error: ") and "top: 3 then, 5 now" in done.stderr, done.stderr[-3000:]
    # The same run's file, its images named another way (relative to
    # another folder): none would be found done, all written twice.
    same = tmp_path / "same.jsonl"
    run(BIN, "localize", "--weights", MODEL, "--map", map_path, "--list", str(listing), "--out", str(same))
    text = same.read_bytes()
    elsewhere = [os.path.relpath(p, str(tmp_path)) for p in images[:3]]
    with pytest.raises(ValueError, match="none of its 3 records names an image of this run"):
        pairloc.ray.localize(None, MODEL, map_path, elsewhere, str(same), resume=True)
    assert same.read_bytes() == text
    csv = tmp_path / "top3.csv"
    run(BIN, "localize", "--weights", MODEL, "--map", map_path, "--list", str(listing), "--out", str(csv))
    text = csv.read_bytes()
    with pytest.raises(ValueError, match="line 1 is not a pairloc JSON Lines record"):
        pairloc.ray.localize(None, MODEL, map_path, images, str(csv), resume=True)
    assert csv.read_bytes() == text


def test_a_folder_is_read_in_the_clis_order(scene, tmp_path):
    """--dir: the same images in the same order as `pairloc localize --dir`
    (a subfolder's where its name sorts, upper case first, a link to a
    folder followed, no extension-only names), and a folder that is not
    there is named in an error, not a traceback."""
    import pairloc.ray

    map_path, _, images, _, _ = scene
    tree = tmp_path / "tree"
    for name in ["c.png", "b/x.png", "a.png", "B/y.PNG", "b/sub/z.jpg", "d.txt", ".png"]:
        (tree / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(images[0], tree / name)
    (tree / "l").symlink_to(tree / "b" / "sub", target_is_directory=True)
    out = tmp_path / "tree.jsonl"
    run(BIN, "localize", "--weights", MODEL, "--map", map_path, "--dir", str(tree), "--out", str(out))
    cli = [json.loads(line)["image"] for line in lines_of(out)]
    assert cli == [str(tree / n) for n in ["B/y.PNG", "a.png", "b/sub/z.jpg", "b/x.png", "c.png", "l/z.jpg"]]
    assert pairloc.ray.images_in(str(tree)) == cli
    missing = tmp_path / "nowhere"
    done = subprocess.run([sys.executable, "-m", "pairloc.ray", "localize", "--weights", MODEL, "--map", map_path, "--dir", str(missing),
                           "--out", str(tmp_path / "x.jsonl")], capture_output=True, text=True)
    assert done.returncode == 1 and done.stderr.startswith("error: ") and str(missing) in done.stderr, done.stderr[-3000:]
    # An image given twice is refused before any cluster is asked, nothing written.
    twice = tmp_path / "twice.jsonl"
    with pytest.raises(ValueError, match=r"is given twice \(inputs 1 and 3\)"):
        pairloc.ray.localize(None, MODEL, map_path, [images[0], images[1], images[0]], str(twice))
    assert not twice.exists() and not os.path.exists(str(twice) + ".run")
