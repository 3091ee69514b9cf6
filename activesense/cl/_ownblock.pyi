"""Types of activesense.cl._ownblock (activesense/cl/_ownblock.c): a robot's own CL block."""

import numpy as np

_Block = tuple[np.ndarray, np.ndarray, np.ndarray]

def propagate_ticks(
    pose: object,
    cov: object,
    phi: object,
    v: object,
    omega: object,
    dt: object,
    Q: object,
    /,
) -> _Block | None: ...
def reset(x: object, P: object, /) -> _Block | None: ...
def own_reset(ids: object, x: object, P: object, i: int, /) -> _Block | None: ...
