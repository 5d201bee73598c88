import numpy as np
import pytest
import warp as wp

from warpknee.fe.device import init_warp

init_warp()


def devices() -> list[str]:
    out = ["cpu"]
    if wp.is_cuda_available():
        out.append("cuda:0")
    return out


@pytest.fixture(params=devices())
def device(request):
    return request.param


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
