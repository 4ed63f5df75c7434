"""Face mesh landmarks and person masks with mediapipe, run as a separate program.

mediapipe 0.10.21 needs numpy < 2, so it may live in its own environment; this file
therefore imports only numpy, mediapipe and the standard library, and talks to the
caller through files:

    python detect_worker.py FRAMES.npy OUT.npz [--static] [--no-mask]

FRAMES.npy: [N, H, W, 3] uint8 RGB. OUT.npz: landmarks [N, 478, 3] float32 (x, y in
pixels of the frame, z in the same pixel scale, as mediapipe gives it), found [N] bool,
mask [N, H, W] uint8 (person probability x 255; [N, 0, 0] with --no-mask). --static
treats every frame as a separate image (no tracking from the previous frame). One line
'frame K' per processed frame goes to stdout so the caller can show progress. Exit
status 3: mediapipe is missing.
"""
import sys


def detect(frames, static: bool, report=None, masks: bool = True):
    import numpy as np
    import mediapipe as mp

    N, H, W = frames.shape[:3]
    landmarks = np.zeros((N, 478, 3), np.float32)
    found = np.zeros(N, bool)
    mask = np.zeros((N, H, W) if masks else (N, 0, 0), np.uint8)
    mesh = mp.solutions.face_mesh.FaceMesh(static_image_mode=static, max_num_faces=1, refine_landmarks=True,
                                           min_detection_confidence=0.5, min_tracking_confidence=0.5)
    seg = mp.solutions.selfie_segmentation.SelfieSegmentation(model_selection=0) if masks else None
    try:
        for i in range(N):
            img = np.ascontiguousarray(frames[i])
            res = mesh.process(img)
            if res.multi_face_landmarks:
                pts = res.multi_face_landmarks[0].landmark
                if len(pts) == 478:
                    landmarks[i] = [(p.x * W, p.y * H, p.z * W) for p in pts]
                    found[i] = True
            if seg is not None:
                m = seg.process(img).segmentation_mask
                mask[i] = np.clip(np.asarray(m) * 255.0 + 0.5, 0, 255).astype(np.uint8)
            if report:
                report(i)
    finally:
        mesh.close()
        if seg is not None:
            seg.close()
    return landmarks, found, mask


def main(argv) -> int:
    args = [a for a in argv if not a.startswith("--")]
    if len(args) != 2:
        print("usage: detect_worker.py FRAMES.npy OUT.npz [--static] [--no-mask]", file=sys.stderr)
        return 2
    try:
        import mediapipe  # noqa: F401
    except ImportError as err:
        print(f"mediapipe is not importable: {err}", file=sys.stderr)
        return 3
    import numpy as np

    frames = np.load(args[0], mmap_mode="r")
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        print(f"{args[0]}: expected [N, H, W, 3] uint8, got {frames.dtype} {list(frames.shape)}", file=sys.stderr)
        return 2

    def report(i):
        print(f"frame {i}", flush=True)

    landmarks, found, mask = detect(frames, "--static" in argv, report, masks="--no-mask" not in argv)
    np.savez(args[1], landmarks=landmarks, found=found, mask=mask)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
