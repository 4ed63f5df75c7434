"""From a person's own video to a training dataset (`imavatar preprocess`).

video.py (decode) -> passes.py (where the face is: detect.py + detect_worker.py run
mediapipe's face mesh and person segmentation in an interpreter that has mediapipe; a
pass on the whole frames, a tile search for small faces (tiles.py), smoothed square crops
(crop.py), a second pass on the crops) -> masks.py -> landmarks.py (478 -> 68 + 2 irises)
-> tracking.py (fit the morphable head: one shape, per-frame expression, pose and camera
translation) -> pipeline.py (write train/test sequences) -> overlay.py + preview.py
(preview.png grid and/or preview.mp4). docs/preprocess.md describes the whole pipeline.
"""
