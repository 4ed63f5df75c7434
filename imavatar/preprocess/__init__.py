"""From a person's own video to a training dataset (`imavatar preprocess`).

video.py (decode) -> detect.py + detect_worker.py (mediapipe face mesh and person masks,
in an interpreter that has mediapipe) -> crop.py (smoothed square crop) -> masks.py ->
landmarks.py (478 -> 68 + 2 irises) -> tracking.py (fit the morphable head) ->
pipeline.py (write train/test sequences and preview.png, preview.py).
"""
