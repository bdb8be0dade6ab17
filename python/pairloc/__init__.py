"""pairloc: camera relocalization from one RGB photo, from Python.

The Rust engine (WGSL compute shaders on any Vulkan device, lavapipe
included) behind a small API::

    import pairloc
    loc = pairloc.Localizer("model.safetensors", "office.map")
    record = loc.localize("query.jpg")          # a path, PNG/JPEG bytes, or an HxWx3 uint8 array
    record["pose"]["center"], record["confidence"]["good"]
    rows = pairloc.embed("model.safetensors", ["a.jpg", "b.jpg"])   # N x 512 float32

`Localizer.localize` returns the record `pairloc localize --format jsonl`
writes for the same image (a dict of the same fields). The GIL is released
while the GPU works, so threads can share the interpreter. Errors are
Python exceptions carrying the library's messages: OSError for files,
ValueError for bad input (a wrong array shape or dtype, a map made with
other weights), RuntimeError for the GPU.
"""
import json
import os

import numpy as np

from . import _pairloc

__all__ = ["Localizer", "embed", "build_map", "add_to_map", "fuse", "evaluate", "version"]
__version__ = _pairloc.version()


def version():
    """The engine's version."""
    return _pairloc.version()


def _count(n):
    """An optional count as the engine takes it: None (its default) or an int."""
    return None if n is None else int(n)


def _degrees(v):
    """An optional angle as the engine takes it: None (its default) or a float."""
    return None if v is None else float(v)


def _rgb(image):
    """An HxWx3 uint8 array as (bytes, width, height); ValueError otherwise."""
    if not isinstance(image, np.ndarray):
        raise TypeError(f"expected a path, bytes or a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"image array must be uint8 (RGB, 0..255), got dtype {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"image array must be height x width x 3 (RGB), got shape {image.shape}")
    return np.ascontiguousarray(image).tobytes(), image.shape[1], image.shape[0]


class Localizer:
    """A map and the weights it was made with, on one Vulkan device.

    weights: a model (.safetensors) from pairloc's trainer, the one the map
        was built with.
    map: a map file from `pairloc map build` (its `.features` file beside
        it, where there is one, enables the geometric modes).
    relpose: "learned", "geometric" or "hybrid" (default: hybrid when the
        map has features, else learned), as `pairloc localize --relpose`.
    intrinsics: the query camera, "fx,fy,cx,cy" (the photos' pixels),
        "fx,fy,cx,cy,width,height", "7scenes" or an intrinsics.txt path
        (default: the map's camera at the photo's size).
    adapter: a substring of the Vulkan adapter's name (default: the best).
    candidates: map images retrieved and verified per query in the
        geometric modes (as `--candidates`; default: the CLI's).
    """

    def __init__(self, weights, map, relpose=None, intrinsics=None, adapter=None, candidates=None):
        self._inner = _pairloc.Localizer(os.fspath(weights), os.fspath(map), relpose, intrinsics, adapter, _count(candidates))

    @property
    def relpose(self):
        """learned, geometric or hybrid: where this localizer's relative poses come from."""
        return self._inner.relpose

    @property
    def candidates(self):
        """Map images verified per query in the geometric modes; None in learned mode."""
        return self._inner.candidates

    def localize(self, image, name=None, index=0):
        """The pose of one image: a dict, `pairloc localize --format jsonl`'s record.

        image: a path (str or os.PathLike), PNG or JPEG bytes, or an
            HxWx3 uint8 RGB array. name: the record's `image` field
            (default: the path, else "<bytes>" or "<array>"). index: the
            record's `index`.
        """
        if isinstance(image, (str, os.PathLike)):
            text = self._inner.localize_path(os.fspath(image), int(index))
        elif isinstance(image, (bytes, bytearray, memoryview)):
            text = self._inner.localize_encoded(bytes(image), name or "<bytes>", int(index))
        else:
            data, width, height = _rgb(image)
            text = self._inner.localize_rgb(data, width, height, name or "<array>", int(index))
        record = json.loads(text)
        if name is not None:
            record["image"] = name
        return record

    def localize_batch(self, images, batch=8):
        """The records of many images, in order. A list of paths goes as
        `pairloc localize` reads files (decoded on other threads while the
        GPU works, `batch` frames a submission), and an unreadable file
        raises; other images go one by one through `localize`."""
        if all(isinstance(image, (str, os.PathLike)) for image in images):
            paths = [os.fspath(image) for image in images]
            records = []
            for line, error, io in self._inner.localize_files(paths, 0, int(batch)):
                if error:
                    raise (OSError if io else ValueError)(error)
                records.append(json.loads(line))
            return records
        return [self.localize(image, index=i) for i, image in enumerate(images)]


def embed(weights, images, adapter=None, batch=8, resize=None, crop=None):
    """Descriptors of image files: an N x D float32 array (D = 512 for
    ResNet34/18), one row per image, in order. resize (short side) and
    crop (centre square) default to the model's, as its maps use them."""
    data, rows, cols = _pairloc.embed(os.fspath(weights), [os.fspath(p) for p in images], adapter, int(batch), resize, crop)
    return np.frombuffer(bytes(data), dtype="<f4").reshape(rows, cols).copy()


def build_map(weights, dataset, out, split="train", intrinsics=None, features=True, max_keypoints=None, sift="auto", adapter=None):
    """`pairloc map build`: encodes a dataset's `split` into the map `out`
    and, with features (and intrinsics from the dataset or `intrinsics`),
    their SIFT features beside it (`out` with extension .features). A map
    already at `out` is replaced, and its features go with it.

    dataset: a 7-Scenes root or scene, a Cambridge folder or dataset_*.txt,
    a COLMAP images.txt or a CSV (as the CLI). sift: "auto", "gpu" or
    "cpu"; max_keypoints: None for the CLI's default. Returns {"added", "images", "with_features"}."""
    added, images, described = _pairloc.build_map(os.fspath(weights), os.fspath(dataset), os.fspath(out), split, False, intrinsics,
                                                  bool(features), _count(max_keypoints), sift, adapter)
    return {"added": added, "images": images, "with_features": described}


def add_to_map(weights, dataset, map, split="train", intrinsics=None, features=True, max_keypoints=None, sift="auto", adapter=None):
    """`pairloc map add`: encodes the images of the dataset that `map`
    lacks (the weights must be the map's) and the features its feature
    file lacks. Returns {"added", "images", "with_features"}."""
    added, images, described = _pairloc.build_map(os.fspath(weights), os.fspath(dataset), os.fspath(map), split, True, intrinsics,
                                                  bool(features), _count(max_keypoints), sift, adapter)
    return {"added": added, "images": images, "with_features": described}


def fuse(record, neighbours=None, translation_threshold=None, rotation_threshold=None):
    """`pairloc fuse` of one query: `record` is one input line of its JSON
    Lines format (a dict or its JSON text: the neighbours' poses and the
    relative poses of the pairs; docs/formats.md), the result its output
    line as a dict. A malformed record raises ValueError. Options left
    None are `pairloc fuse`'s defaults (5 neighbours, 20 degrees)."""
    line = record if isinstance(record, str) else json.dumps(record)
    return json.loads(_pairloc.fuse(line, _count(neighbours), _degrees(translation_threshold), _degrees(rotation_threshold)))


def evaluate(weights, map, dataset, split="test", relpose=None, intrinsics=None, candidates=None, top=None, adapter=None):
    """`pairloc eval --report`: localizes a dataset split with ground-truth
    poses against `map` and returns the report (per scene: median errors,
    recall, the retrieval-only baseline, pose sources) as a dict."""
    return json.loads(_pairloc.evaluate(os.fspath(weights), os.fspath(map), os.fspath(dataset), split, relpose, intrinsics,
                                        _count(candidates), _count(top), adapter))
