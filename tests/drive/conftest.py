"""A short rendered video of a known head, shared by the drive tests that run the face mesh."""
import pytest


@pytest.fixture(scope="session")
def rendered(tmp_path_factory):
    """(sequence folder of builtin:0's synthetic test frames at 192 px, those frames in the middle of a
    256 x 192 mp4, its frames [N, 192, 256, 3])."""
    from drive_helpers import rendered_video

    return rendered_video(tmp_path_factory.mktemp("drive_video"))
