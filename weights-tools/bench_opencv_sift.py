"""The peer of pairloc's SIFT benchmark (`cargo bench --bench pipeline --
SIFT`): OpenCV's SIFT on the same photo at the same size, with pairloc's
settings (src/features/mod.rs: 1024 keypoints, contrast threshold 0.001,
3 layers, edge threshold 10, sigma 1.6), median ms per image.

OpenCV always upsamples 2x first; pairloc upsamples only images whose
short side is under 480, so at 640x480 the two do different work: both
lines are printed, OpenCV on the photo as given and on it halved
(320x240 upsampled: a 640x480 base, pairloc's work at 640x480).

    pip install opencv-python-headless numpy
    python weights-tools/bench_opencv_sift.py [--threads 2] [--iters 20]
"""
import argparse
import os
import statistics
import time

import cv2


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--image", default=os.path.join(here, "..", "tests", "fixtures", "images", "coffee.png"))
    args = ap.parse_args()
    cv2.setNumThreads(args.threads)
    photo = cv2.resize(cv2.imread(args.image, cv2.IMREAD_GRAYSCALE), (640, 480), interpolation=cv2.INTER_LINEAR)
    sift = cv2.SIFT_create(nfeatures=1024, nOctaveLayers=3, contrastThreshold=0.001, edgeThreshold=10, sigma=1.6)
    for label, image in [("640x480 (upsampled to 1280x960)", photo), ("320x240 (upsampled to 640x480)", cv2.resize(photo, (320, 240), interpolation=cv2.INTER_AREA))]:
        for _ in range(args.warmup):
            sift.detectAndCompute(image, None)
        ms = []
        for _ in range(args.iters):
            t = time.perf_counter()
            keypoints, _ = sift.detectAndCompute(image, None)
            ms.append((time.perf_counter() - t) * 1e3)
        print(f"OpenCV {cv2.__version__} SIFT, {args.threads} threads, {label}, cap 1024: "
              f"median {statistics.median(ms):.1f} ms, min {min(ms):.1f} ms ({len(keypoints)} keypoints)")


if __name__ == "__main__":
    main()
