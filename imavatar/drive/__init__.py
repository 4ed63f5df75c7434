"""Driving an avatar with a face from a video or a webcam, frame by frame.

    sources.py        frames from a video file (every one) or a webcam (the newest only)
    stream.py         the face mesh as one persistent mediapipe process (stream_worker.py), frames through a pipe
    fit.py            the per-frame fit: Levenberg-Marquardt on the tracker's objective, from the previous frame
    rig.py            the fixed-identity head's landmarks and their derivatives, fast (LandmarkModel's twin)
    identity.py       the driver's head, its identity (a batch fit of the first frames, or a dataset) and camera
    retarget.py       relative (default) or absolute transfer onto the avatar
    filters.py        One Euro smoothing
    driver.py         Driver: a frame in, the avatar's expression and pose out (what a window calls per frame)
    record.py         the files `imavatar drive` writes
"""
