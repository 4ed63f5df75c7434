"""A persistent face-mesh process: mediapipe FaceMesh in tracking mode, frames in and landmarks out
through its standard input and output, one frame at a time.

mediapipe 0.10.21 needs numpy < 2, so this program may run in another environment than its caller
(.venv-preprocess); it imports only numpy, mediapipe and the standard library.

    python stream_worker.py [--static]

Protocol (little-endian, preprocess/detect_worker.py's conventions for the values):
  worker -> caller, once:  b"RDY1"                                  (the face mesh is loaded)
  caller -> worker:        b"FRM1", int32 id, uint32 H, uint32 W, H*W*3 bytes RGB
  worker -> caller:        b"RES1", int32 id, uint32 found, 478*3 float32 landmarks (x, y in pixels,
                           z in the same scale)
  caller -> worker:        b"SEG1", int32 id, 0, 0                  (segment the last frame sent)
  worker -> caller:        b"MSK1", int32 id, uint32 H, uint32 W, H*W bytes (person probability x 255)
The person segmentation is a separate request so a live caller that does not need it never waits
for it, and one that does can ask after it has shown the frame.
The tracker keeps its state between frames (each frame starts from the last one's face). End of
input ends the program (exit status 0), so it never outlives the caller; SIGINT is ignored here,
the caller handles Ctrl-C and closes the pipe. Exit status 3: mediapipe is missing; 2: a bad message.
"""
import os
import signal
import struct
import sys

N_POINTS = 478
HEADER = struct.Struct("<4siII")  # kind, id, two values


def read_exactly(stream, n: int):
    """n bytes from `stream`, or None at end of input (also in the middle of a message)."""
    buf = bytearray(n)
    view, got = memoryview(buf), 0
    while got < n:
        k = stream.readinto(view[got:])
        if not k:
            return None
        got += k
    return buf


def serve(inp, out, static: bool) -> int:
    import numpy as np
    import mediapipe as mp

    mesh = mp.solutions.face_mesh.FaceMesh(static_image_mode=static, max_num_faces=1, refine_landmarks=True,
                                           min_detection_confidence=0.5, min_tracking_confidence=0.5)
    seg = None
    out.write(b"RDY1")
    out.flush()
    try:
        img = None
        while True:
            head = read_exactly(inp, HEADER.size)
            if head is None:
                return 0
            kind, fid, H, W = HEADER.unpack(head)
            if kind == b"SEG1" and img is not None:
                if seg is None:
                    seg = mp.solutions.selfie_segmentation.SelfieSegmentation(model_selection=0)
                m = np.asarray(seg.process(img).segmentation_mask)
                mask = np.clip(m * 255.0 + 0.5, 0, 255).astype(np.uint8)
                out.write(HEADER.pack(b"MSK1", fid, *mask.shape) + mask.tobytes())
                out.flush()
                continue
            if kind != b"FRM1" or H * W == 0 or H * W > 1 << 26:
                print(f"stream worker: unexpected message {bytes(head)!r}", file=sys.stderr)
                return 2
            data = read_exactly(inp, H * W * 3)
            if data is None:
                return 0
            img = np.frombuffer(data, np.uint8).reshape(H, W, 3)
            points = np.zeros((N_POINTS, 3), np.float32)
            found = 0
            res = mesh.process(img)
            if res.multi_face_landmarks and len(res.multi_face_landmarks[0].landmark) == N_POINTS:
                points[:] = [(p.x * W, p.y * H, p.z * W) for p in res.multi_face_landmarks[0].landmark]
                found = 1
            out.write(HEADER.pack(b"RES1", fid, found, 0) + points.tobytes())
            out.flush()
    except BrokenPipeError:
        return 0  # the caller went away
    finally:
        mesh.close()
        if seg is not None:
            seg.close()


def main(argv) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # the protocol owns the original stdout; anything a library prints goes to stderr instead
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    try:
        import mediapipe  # noqa: F401
    except ImportError as err:
        print(f"mediapipe is not importable: {err}", file=sys.stderr)
        return 3
    return serve(sys.stdin.buffer, out, "--static" in argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
