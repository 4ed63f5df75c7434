"""Fixtures shared across the test folders."""
import os

import pytest

# keep tests from fighting over the two cores, and make timings reproducible
os.environ.setdefault("OMP_NUM_THREADS", "2")


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """A 32 px synthetic dataset of the built-in head: 12 train and 4 test frames."""
    from imavatar.data.synth import SynthConfig, generate
    from imavatar.morphable.subject import resolve_subject

    out = tmp_path_factory.mktemp("tiny_data")
    generate(out, resolve_subject("builtin:0"), SynthConfig(resolution=32, train_frames=12, test_frames=4),
             overwrite=True, progress=False)
    return out
