import pytest
import torch

from imavatar.data.camera import default_world_mat
from imavatar.deform.toy import toy_head_spec
from imavatar.fields import BlobSDF, preset
from imavatar.morphable import MorphableHead
from imavatar.models import ImplicitAvatar


@pytest.fixture(autouse=True)
def one_thread():
    """These tests run many small tensor operations: extra intra-op threads only add
    synchronisation, which on a busy 2-core machine costs more than the work."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def camera():
    """(S, focal in units of S) -> world_mat [3, 4], K [3, 3]: the default camera at (0, 0, 4)."""
    def make(S: int, focal: float = 3.0, dtype=torch.float32):
        K = torch.tensor([[-focal * S, 0, S / 2], [0, focal * S, S / 2], [0, 0, 1.0]], dtype=dtype)
        return default_world_mat().to(dtype), K
    return make


@pytest.fixture
def toy_head():
    return MorphableHead(toy_head_spec())


def head_blob(feature_dim: int = 32) -> BlobSDF:
    """A head-like smooth union: skull, jaw, nose, cheeks (~0.64 units wide, like the scaled head)."""
    return BlobSDF([[0, 0.05, 0], [0, -0.2, 0.1], [0, 0, 0.33], [0.2, 0.1, 0.15], [-0.2, 0.1, 0.15]],
                   [0.32, 0.2, 0.06, 0.08, 0.08], k=0.08, feature_dim=feature_dim)


@pytest.fixture
def deformed_scene(toy_head):
    """A blob head under a non-trivial learned-looking deformation and a 2-frame condition."""
    torch.manual_seed(0)
    av = ImplicitAvatar(toy_head, preset("cpu"), geometry=head_blob())
    with torch.no_grad():
        av.deformer.field.skinning.weight.normal_(0, 0.3)
        av.deformer.field.blendshapes.weight.normal_(0, 0.002)
    expr, pose = toy_head.zeros(2)
    pose[0, 3:6] = torch.tensor([0.15, 0.3, 0.05])
    pose[1, 3:6] = torch.tensor([-0.1, -0.25, 0.0])
    pose[:, 6] = torch.tensor([0.35, 0.05])
    expr[0, :10] = 1.0
    expr[1, :10] = -1.5
    return av, av.condition(expr, pose)

