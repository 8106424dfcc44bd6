"""Reader for LIBERO's init-state files without importing torch.

LIBERO stores its fixed initial states with torch.save; the archive's data.pkl holds a plain
pickled numpy float64 array of shape (n_states, 1 + nq + nv) and no tensor storages. We read
that pickle with an unpickler that only admits numpy's array reconstruction, so the worker
needs no torch (whose Linux wheel drags in gigabytes of CUDA libraries).
"""

from __future__ import annotations

import io
import pickle
import zipfile
from typing import Any, NoReturn

import numpy as np

_ALLOWED = {
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "scalar"),
    ("_codecs", "encode"),  # how protocol-2 pickles spell raw bytes
}


class _NumpyOnlyUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:  # pickle's API
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"init-state file references {module}.{name}; only numpy arrays are allowed")

    def persistent_load(self, pid: Any) -> NoReturn:  # torch tensors would arrive here
        raise pickle.UnpicklingError("init-state file holds torch tensor storages, not a numpy array")


def load_init_states(path: str, single: bool = False) -> np.ndarray:
    """All states of a file, shape (n_states, state_dim). `single`: the file holds one flattened
    state (LIBERO-Plus Layout instances), returned as one row."""
    with zipfile.ZipFile(path) as archive:
        pickles = [n for n in archive.namelist() if n.endswith("/data.pkl") or n == "data.pkl"]
        if len(pickles) != 1:
            raise ValueError(f"{path}: expected one data.pkl in the archive, found {pickles}")
        data = archive.read(pickles[0])
    states = _NumpyOnlyUnpickler(io.BytesIO(data)).load()
    states = np.asarray(states, dtype=np.float64)
    if single and states.ndim == 1:
        states = states.reshape(1, -1)
    if states.ndim != 2:
        raise ValueError(f"{path}: init states have shape {states.shape}, expected (n_states, state_dim)")
    return states
