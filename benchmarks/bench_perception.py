"""JPEG decode plus landmark extraction, ms per 640x480 frame on one core, against plain
``cv2.imdecode`` of the same frames, measured in the same run.

    .venv/bin/python benchmarks/bench_perception.py [--frames F] [--repeat N] [--accuracy]
    .venv/bin/python benchmarks/bench_perception.py --log FIELD.mcap [--every K] [--repeat N]
        [--parts]

Frames: the yard of bench_render.py rendered along the robot's loop with the default effects,
encoded as JPEG (quality 90) once. Timed: decode only (baseline); decode + marker extraction
(ArUco 6x6 and AprilTag 36h11 dictionaries, the default edge-line refinement, pose and
covariance); the same with OpenCV's own sub-pixel refinement instead; decode + blob
extraction; decode + both. OpenCV is held to one thread. Best of N passes over F frames.

``--log``: instead, the frames of a field log (``hil simulate``; every K-th, decoded to
colour once, not timed) with the log's own marker and blob settings (its ``pipeline``
metadata) and calibration: CPU ms a frame of the marker extractor, of OpenCV's
``detectMarkers`` alone on the grey frame and of the grey conversion alone (so the rest is
the extractor's own Python: refinement, poses, covariances), and of the blob extractor,
each also as a ratio to ``detectMarkers`` (timed in turn on each frame, so the ratios hold
on a machine whose speed changes; to compare with another checkout, run this script with
``PYTHONPATH=<its root>`` and compare the ratios).

``--parts`` (with ``--log``) also times the extractor's array code part by part against its
reference (the code of 27f46b3 kept in tests/perception/reference_perception.py), in turn.

``--accuracy`` also prints, per corner refinement, the corner error against the renderer's
truth (150 random single-post scenes, markers >= 20 px seen within 60 degrees, clean and
default effects) and the residual of the 4 real ChArUco photos of ../shared/data/images/aruco
fitted as one planar board (the figures of docs/perception.md).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_render import poses, yard  # noqa: E402

from hil_mocks.render import ImageEffects, Post, RenderCamera, Renderer, RenderWorld  # noqa: E402
from perception.blobs import BlobExtractor  # noqa: E402
from perception.camera import CameraModel  # noqa: E402
from perception.markers import MarkerExtractor, MarkerSettings  # noqa: E402

DICTS = ("DICT_6X6_250", "DICT_APRILTAG_36h11")


def best_ms(jpegs: list[np.ndarray], fn: Callable[[np.ndarray], object], repeats: int
            ) -> tuple[float, float]:
    """(best wall-clock ms/frame, best CPU ms/frame: this process only, which on a shared
    machine is the steadier figure)."""
    wall = cpu = float("inf")
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for buf in jpegs:
            fn(cv2.imdecode(buf, cv2.IMREAD_COLOR))
        wall = min(wall, (time.perf_counter() - t0) / len(jpegs))
        cpu = min(cpu, (time.process_time() - c0) / len(jpegs))
    return wall * 1e3, cpu * 1e3


REFINEMENTS = ("lines", "subpix", "contour", "none")
ARUCO = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "images" / "aruco"


def rendered_corner_errors(model: CameraModel, effects: ImageEffects, refinement: str,
                           dictionary: str) -> np.ndarray:
    """Max corner error (px) per usable marker over 150 seeded random scenes."""
    ex = MarkerExtractor(model, MarkerSettings(dictionaries=(dictionary,),
                                               refinement=refinement))
    rng = np.random.default_rng(0)
    errs = []
    for trial in range(150):
        post = Post(float(rng.uniform(1, 7)), float(rng.uniform(-2, 2)),
                    int(rng.integers(0, 200)), dictionary=dictionary,
                    yaw_rad=math.pi + float(rng.uniform(-0.6, 0.6)))
        pan = math.atan2(post.y_m, post.x_m) + float(rng.uniform(-0.3, 0.3))
        frame = Renderer(RenderWorld((post,)), effects=effects, seed=trial).render(
            0.0, 0.0, 0.0, pan, float(rng.uniform(-0.1, 0.2)))
        found = ex.extract(frame.image)
        dets = found.detections + tuple(g.detection for g in found.gated)
        for m in frame.markers:
            if (not m.inside or m.occluded or m.side_px < 20
                    or m.view_angle_rad > math.radians(60)):
                continue
            same = [d.image_points_px for d in dets if d.true_id == m.marker_id]
            if same:
                errs.append(min(float(np.abs(c - m.corners_px).max()) for c in same))
    return np.array(errs)


def board_residual(refinement: str) -> tuple[float, float]:
    """Fit the 17 markers of each ChArUco photo as one 5x7 board (marker/square ratio fitted
    too): (per-coordinate residual std in px, fitted ratio)."""
    from scipy.optimize import minimize_scalar

    cam = CameraModel.from_opencv_yaml(ARUCO / "tutorial_camera_charuco.yml")
    ex = MarkerExtractor(cam, MarkerSettings(refinement=refinement))
    dets = [ex.detect_corners(cv2.imread(str(ARUCO / f"img_0{i}.jpg")))[0] for i in range(4)]
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250)

    def resid(ratio: float) -> np.ndarray:
        board = cv2.aruco.CharucoBoard((5, 7), 1.0, ratio, dictionary)
        objs, ids_b = board.getObjPoints(), board.getIds().ravel()
        out = []
        for _, c, ids, _, _ in dets:
            obj = np.concatenate([np.asarray(objs[int(np.nonzero(ids_b == i)[0][0])]).reshape(4, 3)
                                  for i in ids])
            img = c.reshape(-1, 2)
            _, rv, tv = cv2.solvePnP(obj, img, cam.K, cam.D)
            rv, tv = cv2.solvePnPRefineLM(obj, img, cam.K, cam.D, rv, tv)
            proj, _ = cv2.projectPoints(obj, rv, tv, cam.K, cam.D)
            out.append(proj.reshape(-1, 2) - img)
        return np.concatenate(out)

    best = minimize_scalar(lambda r: float(np.mean(resid(r) ** 2)), bounds=(0.4, 0.6),
                           method="bounded")
    e = resid(float(best.x))
    return float(np.sqrt(np.sum(e**2) / (e.size - 6 * len(dets) - 1))), float(best.x)


def accuracy(model: CameraModel) -> None:
    print("corner error vs renderer truth (px; markers >= 20 px within 60 deg) and the real"
          " ChArUco board residual:")
    print(f"{'refinement':10s} {'effects':8s} {'dictionary':20s} {'n':>4s} {'mean':>6s} "
          f"{'p95':>6s} {'max':>6s}")
    for ref in REFINEMENTS:
        for name, fx in (("clean", ImageEffects.clean()), ("default", ImageEffects())):
            for dictionary in DICTS:
                e = rendered_corner_errors(model, fx, ref, dictionary)
                print(f"{ref:10s} {name:8s} {dictionary:20s} {len(e):4d} {e.mean():6.3f} "
                      f"{np.percentile(e, 95):6.3f} {e.max():6.3f}")
        sigma, ratio = board_residual(ref)
        print(f"{ref:10s} real ChArUco photos: residual {sigma:.3f} px per coordinate "
              f"(fitted marker/square ratio {ratio:.3f})")


def bench_log(path: Path, every: int, repeats: int, parts: bool = False) -> None:
    """The ``--log`` figures (module docstring)."""
    import json

    from hil.pipeline.stages import log_metadata
    from logs import read_messages
    from perception.blobs import BlobSettings

    pipeline = json.loads(log_metadata(path).get("pipeline", "{}"))
    cal = None
    images: list[np.ndarray] = []
    with read_messages([path], topics=["/camera/calibration", "/camera/image"]) as stream:
        k = 0
        for rec in stream:
            msg = rec.decode()
            if rec.topic == "/camera/calibration":
                cal = cal or msg
                continue
            if k % every == 0:
                im = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
                if im is not None:
                    images.append(np.asarray(im))
            k += 1
    if cal is None or not images:
        raise SystemExit(f"{path}: no /camera/calibration or no /camera/image")
    model = CameraModel.from_fields(width=cal.width, height=cal.height,
                                    distortion_model=cal.distortion_model, D=list(cal.D),
                                    K=list(cal.K), R=list(cal.R), P=list(cal.P))
    markers = MarkerExtractor(model, MarkerSettings.from_mapping(pipeline.get("markers", {})))
    blobs = BlobExtractor(model, BlobSettings.from_mapping(pipeline["blobs"])) if pipeline.get(
        "blobs") else None
    detector = markers._detectors[0][1]  # OpenCV's call alone (the first dictionary's)
    grey = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in images]

    found = [markers.extract(im) for im in images]
    n_m = sum(len(f.detections) + len(f.gated) for f in found) / len(images)
    # per frame, each timed in turn (a slow spell of the shared machine hits all alike)
    parts: list[tuple[str, Callable[[int], object]]] = [
        ("marker extractor", lambda i: markers.extract(images[i])),
        ("  OpenCV detectMarkers alone", lambda i: detector.detectMarkers(grey[i])),
        ("  grey conversion alone", lambda i: cv2.cvtColor(images[i], cv2.COLOR_BGR2GRAY))]
    if blobs is not None:
        b = blobs
        parts.append(("blob extractor", lambda i: b.extract(images[i])))
    best = [float("inf")] * len(parts)
    for _ in range(repeats):
        spent = [0.0] * len(parts)
        for i in range(len(images)):
            for k, (_, fn) in enumerate(parts):
                c0 = time.process_time()
                fn(i)
                spent[k] += time.process_time() - c0
        best = [min(x, y / len(images) * 1e3) for x, y in zip(best, spent)]
    rows = [(name, ms) for (name, _), ms in zip(parts, best)]
    rows.insert(1, ("  the extractor's own (the rest)", best[0] - best[1] - best[2]))
    print(f"{path.name}: {len(images)} frames (every {every}), {n_m:.2f} markers a frame found "
          f"(accepted or gated); best of {repeats}, 1 OpenCV thread, CPU ms a frame")
    for name, ms in rows:
        print(f"{name:36s} {ms:8.3f} {ms / best[1]:6.2f}x detectMarkers")
    if parts:
        bench_parts(markers, grey, repeats)


def bench_parts(markers: MarkerExtractor, grey: list[np.ndarray], repeats: int) -> None:
    """``--parts``: the extractor's array code against its reference (the code of 27f46b3,
    tests/perception/reference_perception.py), part by part on the log's markers, in turn."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo's tests/
    from perception import refine
    from perception.markers import estimate_marker_poses, landmark_point, normalize_detections
    from tests.perception import reference_perception as ref

    cam, s = markers.camera, markers.settings
    modules = markers._modules[s.dictionaries[0]]
    det = markers._detectors[0][1]
    found = [normalize_detections(*det.detectMarkers(g)[:2])[0] for g in grey]
    frames = [(g, c) for g, c in zip(grey, found) if len(c)]
    done = [(g, refine.refine_corners_lines(g, c, cam, modules)[0]) for g, c in frames]
    structures = [refine.line_corner_covariances(c) for _, c in done]
    poses = [p for (_, c), st in zip(done, structures) for p in
             estimate_marker_poses(c, cam, s.marker_side_m, s.corner_sigma_px, st)
             if p is not None]
    side, sigma, off = s.marker_side_m, s.corner_sigma_px, s.axis_offset_m
    pairs: list[tuple[str, Callable[[], object], Callable[[], object]]] = [
        ("edge-line refinement (2 passes)",
         lambda: [ref.refine_corners_lines(g, c, cam, modules) for g, c in frames],
         lambda: [refine.refine_corners_lines(g, c, cam, modules) for g, c in frames]),
        ("corner structures",
         lambda: [ref.line_corner_covariances(c) for _, c in done],
         lambda: [refine.line_corner_covariances(c) for _, c in done]),
        ("poses (IPPE, Gauss-Newton, covariance)",
         lambda: [ref.estimate_marker_poses(c, cam, side, sigma, st)
                  for (_, c), st in zip(done, structures)],
         lambda: [estimate_marker_poses(c, cam, side, sigma, st)
                  for (_, c), st in zip(done, structures)]),
        ("landmark points",
         lambda: [ref.landmark_point(p, off) for p in poses],
         lambda: [landmark_point(p, off) for p in poses]),
    ]
    best = [[float("inf")] * 2 for _ in pairs]
    for _ in range(repeats):
        for k, (_, *fns) in enumerate(pairs):
            for side_k, fn in enumerate(fns):
                c0 = time.process_time()
                fn()
                best[k][side_k] = min(best[k][side_k], time.process_time() - c0)
    n = len(grey)
    print(f"the extractor's parts, reference (27f46b3) / now, CPU ms a frame (of all {n}), "
          f"best of {repeats}, timed in turn:")
    for (name, *_), (a, b) in zip(pairs, best):
        print(f"  {name:40s} {a / n * 1e3:7.3f} {b / n * 1e3:7.3f}  ({b / a:.2f}x)")


def _at_least_2(text: str) -> int:
    n = int(text)
    if n < 2:
        raise argparse.ArgumentTypeError(f"must be >= 2, got {n}")
    return n


def main() -> None:
    lines = (__doc__ or "").strip().splitlines()
    ap = argparse.ArgumentParser(description=lines[0], epilog="\n".join(lines[1:]),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=150, metavar="F", help="frames rendered")
    ap.add_argument("--repeat", type=_at_least_2, default=5, metavar="N",
                    help="measure each figure N >= 2 times, keep the best (default 5)")
    ap.add_argument("--accuracy", action="store_true")
    ap.add_argument("--log", type=Path, metavar="FIELD.mcap",
                    help="time the extractors on this field log's frames instead")
    ap.add_argument("--parts", action="store_true",
                    help="with --log: the extractor's parts against their reference code")
    ap.add_argument("--every", type=int, default=1, metavar="K",
                    help="with --log: every K-th frame (default 1)")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    if args.log is not None:
        bench_log(args.log, max(1, args.every), args.repeat, args.parts)
        return
    renderer = Renderer(yard(), seed=2)
    jpegs = []
    for p in poses(args.frames):
        ok, buf = cv2.imencode(".jpg", renderer.render(*p).image,
                               [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok
        jpegs.append(buf)
    cam = RenderCamera.tutorial()
    model = CameraModel(cam.K, cam.D, cam.width_px, cam.height_px)
    markers = MarkerExtractor(model, MarkerSettings(dictionaries=DICTS))
    subpix = MarkerExtractor(model, MarkerSettings(dictionaries=DICTS, refinement="subpix"))
    blobs = BlobExtractor(model)
    n_markers = sum(len(markers.extract(cv2.imdecode(b, cv2.IMREAD_COLOR)).detections)
                    for b in jpegs) / len(jpegs)
    n_blobs = sum(len(blobs.extract(cv2.imdecode(b, cv2.IMREAD_COLOR)).detections)
                  for b in jpegs) / len(jpegs)
    base = best_ms(jpegs, lambda im: None, args.repeat)
    rows = [
        ("imdecode (baseline)", base),
        ("imdecode + markers", best_ms(jpegs, markers.extract, args.repeat)),
        ("imdecode + markers (OpenCV subpix)", best_ms(jpegs, subpix.extract, args.repeat)),
        ("imdecode + blobs", best_ms(jpegs, blobs.extract, args.repeat)),
        ("imdecode + markers + blobs",
         best_ms(jpegs, lambda im: (markers.extract(im), blobs.extract(im)), args.repeat)),
    ]
    print(f"{len(jpegs)} JPEG frames 640x480 (mean {np.mean([len(b) for b in jpegs]) / 1e3:.0f}"
          f" kB), {n_markers:.1f} markers and {n_blobs:.1f} blobs accepted per frame; best of "
          f"{args.repeat}, 1 OpenCV thread")
    print(f"{'':36s} {'wall ms':>8s} {'ratio':>6s} {'CPU ms':>8s} {'ratio':>6s}")
    for name, (ms, cpu) in rows:
        print(f"{name:36s} {ms:8.2f} {ms / base[0]:5.2f}x {cpu:8.2f} {cpu / base[1]:5.2f}x")
    if args.accuracy:
        accuracy(model)


if __name__ == "__main__":
    main()
