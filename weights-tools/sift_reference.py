"""Builds the SIFT reference in tests/fixtures/sift/ with OpenCV.

pairloc's SIFT (GPU, src/features/gpu.rs; CPU, kornia-imgproc) follows
OpenCV's `cv::SIFT`; tests/gpu_sift.rs checks both against what OpenCV
itself finds on the fixture photos, with pairloc's settings
(src/features/mod.rs, FeatureOptions::default()): 1024 keypoints, contrast
threshold 0.001, 3 layers per octave, edge threshold 10, sigma 1.6. The
photos' short sides are under 480, so pairloc upsamples them 2x first, as
OpenCV always does.

OpenCV sees its own grey image (cvtColor, rounded to u8); that image is
written beside the keypoints, and the Rust test reads it, so both start
from the same pixels.

    pip install opencv-python-headless numpy
    python weights-tools/sift_reference.py [--out tests/fixtures/sift]

Written per image (stem: chelsea, coffee, rocket):
  <stem>.gray.png         the grey image (8-bit)
  <stem>.keypoints.npy    [N, 6] float32: x, y, size, angle, response, octave
                          (OpenCV's cv::KeyPoint fields, its order)
  <stem>.descriptors.npy  [N, 128] uint8: OpenCV's descriptors (integers
                          0..255, as it computes them, before RootSIFT)
"""
import argparse
import os

import cv2
import numpy as np

IMAGES = ["chelsea.png", "coffee.png", "rocket.jpg"]
MAX_KEYPOINTS = 1024
CONTRAST_THRESHOLD = 0.001
OCTAVE_LAYERS = 3
EDGE_THRESHOLD = 10
SIGMA = 1.6


def main() -> None:
    here = os.path.dirname(os.path.abspath(__file__))
    images = os.path.join(here, "..", "tests", "fixtures", "images")
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=os.path.join(here, "..", "tests", "fixtures", "sift"))
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    sift = cv2.SIFT_create(
        nfeatures=MAX_KEYPOINTS,
        nOctaveLayers=OCTAVE_LAYERS,
        contrastThreshold=CONTRAST_THRESHOLD,
        edgeThreshold=EDGE_THRESHOLD,
        sigma=SIGMA,
    )
    for name in IMAGES:
        stem = os.path.splitext(name)[0]
        bgr = cv2.imread(os.path.join(images, name), cv2.IMREAD_COLOR)
        gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        keypoints, descriptors = sift.detectAndCompute(gray, None)
        table = np.array([[k.pt[0], k.pt[1], k.size, k.angle, k.response, k.octave] for k in keypoints], dtype=np.float32)
        # OpenCV's descriptors are integers in 0..255 stored as float32.
        assert np.all(descriptors == np.round(descriptors)) and descriptors.max() <= 255
        cv2.imwrite(os.path.join(args.out, f"{stem}.gray.png"), gray)
        np.save(os.path.join(args.out, f"{stem}.keypoints.npy"), table)
        np.save(os.path.join(args.out, f"{stem}.descriptors.npy"), descriptors.astype(np.uint8))
        print(f"{name}: {gray.shape[1]}x{gray.shape[0]}, {len(keypoints)} keypoints (OpenCV {cv2.__version__})")


if __name__ == "__main__":
    main()
