"""Batch localization beyond one machine, on Ray Data.

    python -m pairloc.ray localize --address ADDR --weights W --map M \\
        (--list F | --dir D) --out O.jsonl [--workers N] [--gpus-per-worker G] [--resume]

or `pairloc.ray.localize(...)` from Python. Ray Data reads the image list;
an actor pool holds one `pairloc.Localizer` per worker (weights and map
loaded once per worker, from paths every node can read); each batch's
records come back to this process and are appended to the output as they
arrive, so a crash or Ctrl-C loses at most the batches in flight, and
`--resume` skips the images already written, as `pairloc localize
--resume` does, and like it goes on only where the run record beside the
file (`O.jsonl.run`) is this run's (a file either began, the other may
resume). A worker that dies is restarted by Ray and its batch run
again; a batch's records are written only once it has come back whole, so
nothing is lost or written twice.

The records are `pairloc localize --format jsonl`'s lines, byte for byte
what the engine writes for the same image (the order is the order batches
finish in). Images that cannot be read are reported on stderr and left
out, as the CLI does.
"""
import argparse
import json
import os
import sys

import ray

from pairloc import _pairloc

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")


def images_in(folder):
    """Image files under `folder`, recursively, in the CLI's --dir order:
    each folder's entries sorted by name, a subfolder's images where its
    name falls among them, symbolic links to folders followed. The same
    order matters beyond the same set: a run begun by one and resumed by
    the other names its inputs alike. A folder that cannot be read raises
    OSError naming it, as the CLI's error does."""
    found = []
    for entry in sorted(os.listdir(folder)):
        path = os.path.join(folder, entry)
        if os.path.isdir(path):
            found += images_in(path)
        elif os.path.splitext(entry)[1].lower() in IMAGE_EXTENSIONS:
            found.append(path)
    return found


def read_list(path):
    """One image path a line; blank lines and # comments skipped (the CLI's --list)."""
    with open(path) as f:
        return [line.strip() for line in f if line.strip() and not line.strip().startswith("#")]


def complete_records(out):
    """(the images already in `out`, the bytes their whole lines take); a
    partial last line is not counted (`resume_file` cuts it). A line that is
    not a JSON Lines record raises ValueError naming the file and the line."""
    if not os.path.exists(out):
        return set(), 0
    with open(out, "rb") as f:
        data = f.read()
    whole = data[: data.rfind(b"\n") + 1]
    done = set()
    for number, line in enumerate(whole.decode(errors="replace").splitlines(), 1):
        if not line.strip():
            continue
        try:
            done.add(json.loads(line)["image"])
        except (ValueError, KeyError, TypeError):
            raise ValueError(f"{out}: line {number} is not a pairloc JSON Lines record; left as it was") from None
    return done, len(whole)


def resume_file(out, weights, map, images, relpose, intrinsics, candidates):
    """The images `out` holds, for a run of `images` resumed with these
    options: its run record must be the run's, and its records must name
    images as `images` does (ValueError naming why, and the file left as it
    was); then a partial last line is cut."""
    done, whole = complete_records(out)
    warning = _pairloc.begin_results(os.fspath(out), os.fspath(weights), os.fspath(map), sorted(done), [os.fspath(p) for p in images], relpose, intrinsics,
                                     candidates)
    if warning:
        print(warning, file=sys.stderr)
    if os.path.exists(out) and os.path.getsize(out) != whole:
        with open(out, "r+b") as f:
            f.truncate(whole)
    return done


class _Worker:
    """One Localizer per actor, for every batch the actor is given."""

    def __init__(self, weights, map, relpose, intrinsics, candidates):
        import pairloc

        self.localizer = pairloc.Localizer(weights, map, relpose=relpose, intrinsics=intrinsics, candidates=candidates)

    def __call__(self, batch):
        import numpy as np

        # The batch as `pairloc localize` takes files: decoded beside the
        # GPU, one submission for the batch. (The JSON Lines record has no
        # index, so the batch's positions in the input are not needed.)
        paths = [str(p) for p in batch["path"]]
        results = self.localizer._inner.localize_files(paths, 0, len(paths))
        lines = np.array([line for line, _, _ in results], dtype=object)
        errors = np.array([error for _, error, _ in results], dtype=object)
        return {"path": batch["path"], "line": lines, "error": errors}


def localize(address, weights, map, images, out, workers=1, gpus_per_worker=0.0, resume=False,
             relpose=None, intrinsics=None, candidates=None, batch_size=8, progress=None):
    """Localizes `images` (paths) on the Ray cluster at `address` into
    `out` (JSON Lines); returns (written, skipped, already done).

    progress(done, all), if given, is called as batches arrive."""
    if candidates is not None:
        candidates = int(candidates)
    if resume:
        done = resume_file(out, weights, map, images, relpose, intrinsics, candidates)
    else:
        done = set()
        _pairloc.begin_results(os.fspath(out), os.fspath(weights), os.fspath(map), [], [os.fspath(p) for p in images], relpose, intrinsics, candidates)
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    todo = [(i, p) for i, p in enumerate(images) if os.fspath(p) not in done]
    mode = "a" if resume else "w"
    written = skipped = 0
    with open(out, mode) as f:
        if not todo:
            return 0, 0, len(done)
        items = [{"path": p} for _, p in todo]
        blocks = max(1, min(len(items), (len(items) + batch_size - 1) // batch_size))
        records = ray.data.from_items(items, override_num_blocks=blocks).map_batches(
            _Worker,
            fn_constructor_kwargs=dict(weights=os.fspath(weights), map=os.fspath(map), relpose=relpose, intrinsics=intrinsics, candidates=candidates),
            batch_size=batch_size,
            concurrency=workers,
            num_cpus=1,
            num_gpus=gpus_per_worker,
            max_restarts=-1,
            max_task_retries=-1,
        )
        for batch in records.iter_batches(batch_size=None, batch_format="numpy"):
            for path, line, error in zip(batch["path"], batch["line"], batch["error"]):
                if error:
                    skipped += 1
                    print(f"skipped {path}: {error}", file=sys.stderr)
                else:
                    f.write(line)
                    written += 1
            f.flush()
            if progress is not None:
                progress(written + skipped, len(todo))
    return written, skipped, len(done)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m pairloc.ray", description="pairloc batch localization on a Ray cluster")
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("localize", help="localize images against a map, into JSON Lines")
    run.add_argument("--address", default=None, help="the Ray cluster (host:port, or auto); default: a local one")
    run.add_argument("--weights", required=True)
    run.add_argument("--map", required=True)
    source = run.add_mutually_exclusive_group(required=True)
    source.add_argument("--list", help="a file of image paths, one a line")
    source.add_argument("--dir", help="a folder of images (PNG, JPEG), recursively")
    run.add_argument("--out", required=True, help="the JSON Lines output")
    run.add_argument("--workers", type=int, default=1, help="actors, one Localizer each")
    run.add_argument("--gpus-per-worker", type=float, default=0.0, help="GPUs Ray reserves per actor")
    run.add_argument("--resume", action="store_true", help="skip the images already in --out")
    run.add_argument("--relpose", default=None, help="learned, geometric or hybrid (as pairloc localize)")
    run.add_argument("--intrinsics", default=None, help="the query camera (as pairloc localize)")
    run.add_argument("--candidates", type=int, default=None, help="map images verified per query in the geometric modes (default: as pairloc localize)")
    run.add_argument("--batch-size", type=int, default=8, help="images per batch handed to a worker")
    args = parser.parse_args(argv)
    try:
        images = read_list(args.list) if args.list else images_in(args.dir)
    except OSError as e:
        parser.exit(1, f"error: {e}\n")
    if not images:
        parser.error("no images given")

    def progress(done, total):
        print(f"\r{done}/{total} images", end="", file=sys.stderr, flush=True)

    try:
        written, skipped, before = localize(args.address, args.weights, args.map, images, args.out, args.workers, args.gpus_per_worker,
                                            args.resume, args.relpose, args.intrinsics, args.candidates, args.batch_size, progress)
    except (ValueError, OSError) as e:
        parser.exit(1, f"error: {e}\n")
    print(f"\nlocalized {written} images, skipped {skipped}, {before} already done", file=sys.stderr)


if __name__ == "__main__":
    main()
