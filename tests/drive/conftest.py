"""A short rendered video of a known head, shared by the drive tests that run the face mesh."""
import numpy as np
import pytest

RES, WIDTH, FRAMES = 192, 256, 12


@pytest.fixture(scope="session")
def rendered(tmp_path_factory):
    """(sequence folder of builtin:0's synthetic test frames at 192 px, those frames in the middle of a
    256 x 192 mp4, its frames [N, 192, 256, 3])."""
    from PIL import Image

    from imavatar.data.synth import SynthConfig, generate
    from imavatar.morphable.subject import resolve_subject
    from imavatar.video_writer import write_mp4
    from drive_helpers import padded

    out = tmp_path_factory.mktemp("drive_video")
    generate(out / "data", resolve_subject("builtin:0"), SynthConfig(resolution=RES, train_frames=1, test_frames=FRAMES,
                                                                     supersample=1), overwrite=True, progress=False)
    seq = out / "data" / "test"
    frames = np.stack([padded(np.array(Image.open(seq / "image" / f"{k}.png").convert("RGB")), WIDTH)
                       for k in range(1, FRAMES + 1)])
    video = out / "face.mp4"
    write_mp4(video, frames, fps=25)  # 256 x 192: no padding
    return seq, video, frames
